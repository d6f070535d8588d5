"""Combinatorial dynamics on a cubical grid: pure functions over arrays and sparse graphs (no file I/O).

- :mod:`.grid` — the grid, cells <-> multi-indices, valid cells, the vertex set of the valid cells.
- :mod:`.cellgraph` — g evaluated once per vertex, Lipschitz estimate, delta, the cell graph F (CSR).
- :mod:`.morse` — SCCs, Morse sets, the Morse graph (transitively reduced), attractors, basins.
- :mod:`.cmgdb_engine` — the same Morse sets / Morse graph through CMGDB (optional engine, test oracle).
"""
