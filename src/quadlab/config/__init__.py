"""Reading quadlab's files: the scenario schema (``schema``), scenarios built from it
(``scenarios``), the gains file (``gains``), and the one TOML reader and error format
(``toml``). Nothing here runs a simulation.

This package's ``__init__`` imports nothing, so that the model layer (``vehicle``) can use
the TOML reader without importing the scenario machinery.
"""
