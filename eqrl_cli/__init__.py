"""The ``eqrl`` command line (installed as the import package ``eqrl_cli``): parse, call the library, render."""
