"""The `foldquad` console command (subcommands are added by each module)."""
import sys


def main(argv=None) -> int:
    print("foldquad: no subcommands yet", file=sys.stderr)
    return 2
