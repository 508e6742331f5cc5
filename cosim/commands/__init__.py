"""The verbs of the ``cosim`` command line, one module each (the table is :mod:`cosim.cli`).

Each module holds its verb's ``add_arguments(parser)`` and ``main(args) -> int``, and nothing
else of substance: it parses, calls the libraries below with typed arguments and prints.
What several verbs parse alike is in :mod:`._arguments` (the node verbs': :mod:`._nodes`).
"""
