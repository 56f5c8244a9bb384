"""One module per CLI command. Each defines ``register(subparsers, common)``,
which adds its parser (with ``parents=[common]``) and sets ``run``: a function
of the parsed arguments that returns the artifact path to print.

Command modules import their stage's heavy libraries inside ``run`` so that
``awac --help`` stays fast.
"""
