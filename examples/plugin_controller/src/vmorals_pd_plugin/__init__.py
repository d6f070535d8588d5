"""Example vmorals plugin (see README.md)."""
