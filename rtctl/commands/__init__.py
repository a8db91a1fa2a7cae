"""One module per `rtctl` subcommand: each has `add_parser(subparsers)` and `main(args) -> int`."""
