"""`python -m vmorals_cli`: the same CLI as `vmorals`.

For ``-m`` Python puts the current directory first on ``sys.path``, so a module placed in a project folder (say a
``torch.py`` or a plugin name written in a manifest) would be imported from there when the command runs inside
it. The current directory is taken off ``sys.path`` before anything else is imported: code runs only from
installed packages (and PYTHONPATH), as under the ``vmorals`` script. A plugin named on the command line
(``--env my_pkg.envs:MyEnv``) must therefore be installed (``pip install -e``) or on PYTHONPATH.
"""

import os
import sys


def _drop_cwd(path: list[str]) -> list[str]:
    """``sys.path`` without the entry ``-m`` prepends for the current directory ('' or its absolute path)."""
    if sys.flags.safe_path or not path:  # python -P: nothing was prepended
        return path
    try:
        cwd = os.path.realpath(os.getcwd())
    except OSError:
        cwd = None
    if path[0] == "" or (cwd is not None and os.path.realpath(path[0]) == cwd):
        return path[1:]
    return path


sys.path[:] = _drop_cwd(sys.path)

from .cli.app import main  # noqa: E402

main()
