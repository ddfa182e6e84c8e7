"""``primitive_wbc_bag_info <bag>``: what ``ros2 bag info`` prints, for a pip install.

Reads the MCAP summary section with the ``mcap`` package (counts per topic, time range, types,
QoS) and the bag's ``metadata.yaml``; warns when the two disagree (a recording that was not
closed cleanly has no ``metadata.yaml`` or a file without a summary). Every chunk is
decompressed and its CRC checked: a damaged chunk is reported with its byte offset, time
range and the messages it held. Exit status: 0, 1 if chunks are damaged, 2 if there is no
readable bag (also: a malformed ``metadata.yaml``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from primitive_wbc.recording import (
    BagSummary,
    DamagedChunk,
    check_chunks,
    read_metadata,
    read_summary,
)


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n} B"


def format_info(
    summary: BagSummary, metadata: dict | None, damaged: list[DamagedChunk] | None = None
) -> str:
    """The ``ros2 bag info``-like text of a bag (``damaged``: from :func:`check_chunks`)."""
    storage = metadata.get("storage_identifier", "mcap") if metadata else "mcap"
    service = {n: t for n, t in summary.topics.items() if n.endswith("/_service_event")}
    plain = {n: t for n, t in summary.topics.items() if n not in service}
    lines = [
        f"Files:             {', '.join(summary.files)}",
        f"Bag size:          {_size(summary.size_bytes)}",
        f"Storage id:        {storage}",
        f"ROS Distro:        {metadata.get('ros_distro', '') if metadata else ''}",
        f"Duration:          {summary.duration_ns * 1e-9:.9f}s (sim time)",
        f"Start:             {summary.start_ns * 1e-9:.9f}",
        f"End:               {summary.end_ns * 1e-9:.9f}",
        f"Messages:          {summary.message_count}",
    ]
    width = max((len(n) for n in summary.topics), default=0)

    def block(title: str, topics: dict) -> None:
        lines.append(f"{title:<19}{len(topics)}")
        for name, t in sorted(topics.items()):
            lines.append(
                f"  Topic: {name:<{width}} | Type: {t.type} | Count: {t.message_count} | "
                "Serialization Format: cdr"
            )

    block("Topic information:", plain)
    block("Services:", service)
    if not summary.complete:
        lines.append(
            "WARNING: unfinished MCAP file (recorder killed?): counts are what could be read"
        )
    if metadata is not None:
        meta_counts = {
            t["topic_metadata"]["name"]: t["message_count"]
            for t in metadata.get("topics_with_message_count", [])
        }
        if meta_counts != summary.counts():
            lines.append("WARNING: metadata.yaml counts differ from the MCAP summary")
    else:
        lines.append("WARNING: no metadata.yaml (recording not closed cleanly?)")
    for d in damaged or []:
        lines.append(f"WARNING: {d.describe()}")
    return "\n".join(lines)


def main(args: list[str] | None = None) -> int:
    """Print a bag's information; exit status 1 if chunks are damaged, 2 if no readable bag."""
    parser = argparse.ArgumentParser(prog="primitive_wbc_bag_info", description=__doc__)
    parser.add_argument("bag", type=Path, help="bag directory (or its .mcap file)")
    parser.add_argument("--json", action="store_true", help="counts per topic as JSON")
    opts = parser.parse_args(args)
    try:
        summary = read_summary(opts.bag)
        try:
            metadata = read_metadata(opts.bag)
        except FileNotFoundError:
            metadata = None
        damaged = check_chunks(opts.bag)
    except (OSError, ValueError) as err:  # FileNotFoundError, BagFormatError among them
        print(f"primitive_wbc_bag_info: {err}", file=sys.stderr)
        return 2
    if opts.json:
        doc = {
            "path": str(summary.path),
            "duration_ns": summary.duration_ns,
            "start_ns": summary.start_ns,
            "message_count": summary.message_count,
            "topics": {
                n: {"type": t.type, "count": t.message_count} for n, t in summary.topics.items()
            },
            "damaged_chunks": [dataclasses.asdict(d) for d in damaged],
        }
        print(json.dumps(doc, indent=2))
    else:
        print(format_info(summary, metadata, damaged))
    return 1 if damaged else 0


if __name__ == "__main__":
    sys.exit(main())
