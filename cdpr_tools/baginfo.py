"""``baginfo``: what ``ros2 bag info`` prints, for bags read with :mod:`cdpr_tools.bag`.

Usage::

    python -m cdpr_tools.baginfo bags/cdpr_20250101_120000.mcap [--metadata]

Every chunk is read and its CRC checked first (``--no-crc-check`` skips the CRC). Exit code 2
(one ``error:`` line on stderr) when the file is missing, truncated, corrupt or not a ros2
MCAP; the line names ``bagrecover`` for a truncated or corrupt file.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from collections.abc import Iterator, Sequence

from cdpr_tools.bag import BagError, BagReader

__all__ = ["describe", "main"]


def _time(ns: int) -> str:
    stamp = dt.datetime.fromtimestamp(ns / 1e9, tz=dt.UTC)
    sec, frac = divmod(ns, 1_000_000_000)
    return f"{stamp:%b %d %Y %H:%M:%S}.{frac:09d} UTC ({sec}.{frac:09d})"


def describe(bag: BagReader, *, metadata: bool = False) -> Iterator[str]:
    """Lines describing ``bag``: files, size, duration, times, counts, topics with QoS."""
    size = sum(p.stat().st_size for p in bag.files)
    yield f"Files:             {', '.join(str(p) for p in bag.files)}"
    yield f"Bag size:          {size / 1e6:.3f} MB"
    yield "Storage id:        mcap"
    yield f"ROS distro:        {bag.bag_metadata.get('ros_distro', '?')}"
    yield f"Duration:          {bag.duration_ns / 1e9:.9f} s"
    if bag.message_count:
        yield f"Start:             {_time(bag.start_time_ns)}"
        yield f"End:               {_time(bag.end_time_ns)}"
    yield f"Messages:          {bag.message_count}"
    width = max((len(t) for t in bag.topics), default=0)
    for k, info in enumerate(bag.topics.values()):
        q = info.qos[0] if info.qos else None
        qos = (
            f"{q.reliability.name.lower()}/{q.durability.name.lower()}/depth {q.depth}"
            if q
            else "no QoS"
        )
        head = "Topic information: " if k == 0 else " " * 19
        yield (
            f"{head}Topic: {info.name:<{width}} | Type: {info.type_name} | "
            f"Count: {info.message_count} | QoS: {qos} ({len(info.qos)} offered)"
        )
    if metadata:
        for name, data in bag.metadata_records:
            if name == "rosbag2":
                continue
            yield f"Metadata {name}:"
            for key, value in data.items():
                lines = value.splitlines() or [""]
                yield f"  {key}: {lines[0]}"
                for line in lines[1:]:
                    yield f"  {' ' * len(key)}  {line}"


def main(args: Sequence[str] | None = None) -> int:
    """Entry point: print the description of one bag."""
    p = argparse.ArgumentParser(prog="baginfo", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", help="a .mcap file or a rosbag2 directory")
    p.add_argument("--metadata", action="store_true", help="also print metadata records")
    p.add_argument("--no-crc-check", action="store_true", help="do not check chunk CRCs")
    ns = p.parse_args(sys.argv[1:] if args is None else list(args))
    try:
        with BagReader(ns.bag, validate_crcs=not ns.no_crc_check) as bag:
            bag.verify()
            for line in describe(bag, metadata=ns.metadata):
                print(line)
    except BagError as err:
        print(f"baginfo: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
