"""One module per ``omnisfm`` subcommand, each exposing ``register(subparsers)``."""
