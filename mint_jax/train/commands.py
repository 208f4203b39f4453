"""`mint train ...` subcommands (filled in by the training modules)."""


def register(sub) -> None:
    """Add `mint train` subcommands to the argparse subparsers `sub`."""
