"""Thin Typer commands: each parses options, calls library code and prints. See app.py."""
