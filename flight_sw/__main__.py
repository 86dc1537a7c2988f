"""``python -m flight_sw``: the flight software's entry point."""

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m flight_sw",
        description="Mars sailplane flight software (HIL client, estimation, control, modes). "
                    "Not implemented yet: the flight-software issue delivers it.")
    parser.parse_args(argv)
    print("flight_sw: no flight software yet; see the flight-software issue", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
