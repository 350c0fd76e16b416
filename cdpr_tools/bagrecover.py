"""``bagrecover``: keep every complete message of a killed, truncated or corrupt bag.

Reads the file as a stream (as ``mcap recover`` and ``ros2 bag reindex`` do) and writes a
valid indexed bag in the same profile, with the same schemas, channels, QoS and metadata
records, and a new ``rosbag2`` record naming the output. Prints what it kept and lost.

Usage::

    bagrecover bags/run_20260101_120000.mcap -o bags/run_20260101_120000_recovered.mcap

Exit code 0 when a bag was written (even if something was lost), 2 (one ``error:`` line on
stderr) when nothing could be written: not an MCAP file, not profile ros2, output exists.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from cdpr_tools.bag import BagError, recover

__all__ = ["main"]


def main(args: Sequence[str] | None = None) -> int:
    """Entry point: recover one bag."""
    p = argparse.ArgumentParser(prog="bagrecover", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", type=Path, help="the damaged .mcap file")
    p.add_argument("-o", "--output", type=Path, required=True, help="the .mcap file to write")
    p.add_argument("-f", "--force", action="store_true", help="overwrite the output file")
    p.add_argument(
        "--no-crc-check",
        action="store_true",
        help="keep chunks whose CRC does not match (they still have to decompress)",
    )
    ns = p.parse_args(sys.argv[1:] if args is None else list(args))
    try:
        report = recover(ns.bag, ns.output, overwrite=ns.force, validate_crcs=not ns.no_crc_check)
    except BagError as err:
        print(f"bagrecover: error: {err}", file=sys.stderr)
        return 2
    for line in report.lines():
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
