"""``python -m protocols``: show the sailplane MAVLink dialect and its generated bindings;
``--install-dialect`` makes it visible to pymavlink's tools (``mavlogdump.py --dialect
sailplane``); ``--new-key FILE`` writes a signing key (:mod:`protocols.signing`)."""

from __future__ import annotations

import argparse
import json
import sys
import xml.etree.ElementTree as ET

from protocols import mavlink


def _summary() -> dict:
    """What the dialect XML itself defines (beyond common.xml), checked against the bindings."""
    root = ET.parse(mavlink.DIALECT_XML).getroot()
    d = mavlink.dialect()
    messages = {m.attrib["name"]: int(m.attrib["id"]) for m in root.iter("message")}
    commands: dict[str, int] = {}
    enums: dict[str, dict[str, int]] = {}
    for enum in root.iter("enum"):
        entries = {e.attrib["name"]: int(e.attrib["value"]) for e in enum.iter("entry")}
        if enum.attrib["name"] == "MAV_CMD":
            commands.update(entries)
        else:
            enums[enum.attrib["name"]] = entries
    for name, msg_id in messages.items():
        if getattr(d, f"MAVLINK_MSG_ID_{name}", None) != msg_id:
            raise RuntimeError(f"bindings {mavlink.bindings_path()} do not match the XML for {name}")
    return {
        "dialect_xml": str(mavlink.DIALECT_XML),
        "sha256": mavlink.dialect_hash(),
        "bindings": str(mavlink.bindings_path()),
        "message_count": len(d.mavlink_map),
        "pymavlink_tools": mavlink.installed_dialect_status(),
        "messages": messages,
        "commands": commands,
        "enums": enums,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m protocols",
        description="Generate (if needed) and describe the sailplane MAVLink dialect bindings.",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--new-key", metavar="FILE", default=None,
                        help="write a new random 32-byte signing key to FILE (hex, mode 0600) and exit")
    parser.add_argument("--install-dialect", action="store_true",
                        help="write the bindings and the XML into the installed pymavlink (dialects/v20, v10) "
                             "so that its tools take --dialect sailplane, and exit")
    parser.add_argument("--pymavlink-dir", metavar="DIR", default=None,
                        help="with --install-dialect: the pymavlink package folder to write into "
                             "(default: the one this interpreter imports)")
    args = parser.parse_args(argv)
    if args.install_dialect:
        try:
            written = mavlink.install_dialect(args.pymavlink_dir)
        except (OSError, RuntimeError) as exc:
            print(f"error: cannot install the dialect: {exc}", file=sys.stderr)
            return 1
        for path in written:
            print(f"wrote {path}")
        print("pymavlink tools now take --dialect sailplane (e.g. mavlogdump.py --dialect sailplane FILE.tlog)")
        return 0
    if args.pymavlink_dir:
        parser.error("--pymavlink-dir goes with --install-dialect")
    if args.new_key:
        from protocols.signing import new_key_file

        try:
            new_key_file(args.new_key)
        except OSError as exc:
            print(f"error: {args.new_key}: {exc.strerror or exc}", file=sys.stderr)
            return 1
        print(f"signing key written to {args.new_key}")
        return 0
    try:
        info = _summary()
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"dialect XML : {info['dialect_xml']}")
    print(f"sha256      : {info['sha256']}")
    print(f"bindings    : {info['bindings']}")
    print(f"pymavlink   : {info['pymavlink_tools']} as --dialect sailplane"
          + ("" if info["pymavlink_tools"] == "installed" else " (python -m protocols --install-dialect)"))
    print(f"messages    : {info['message_count']} in dialect; sailplane's own:")
    for name, msg_id in info["messages"].items():
        print(f"  {msg_id:>6}  {name}")
    print("commands:")
    for name, value in info["commands"].items():
        print(f"  {value:>6}  {name}")
    for enum, entries in info["enums"].items():
        print(f"{enum}:")
        for name, value in entries.items():
            print(f"  {value:>6}  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
