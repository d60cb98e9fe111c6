"""One module per ``skillcell`` subcommand; each exposes ``register(subparsers)``.

A module's ``register`` adds its subparser and sets ``handler`` (a callable taking the parsed
``argparse.Namespace`` and returning the exit status) with ``parser.set_defaults``.
"""
