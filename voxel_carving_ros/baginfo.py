"""`voxel-carving info IN.mcap`: what a bag holds (topics, counts, rates, span, attachments), and what
of it is damaged. A linear scan of the container: no message is deserialised, no ROS needed."""
from __future__ import annotations

import json
import sys
from datetime import datetime, timezone

import yaml

from .bag import RIG_ATTACHMENT, BagContents, BagError, read_bag


def _qos(channel) -> str:
    try:
        profiles = yaml.safe_load(channel.metadata.get("offered_qos_profiles") or "")
        p = profiles[0]
        return f"{p.get('reliability', '?')}/{p.get('durability', '?')}"
    except Exception:  # noqa: BLE001 (absent or odd metadata: no QoS column entry)
        return ""


def bag_info(path) -> dict:
    """Summary of a bag from a linear scan (damage tolerant; see bag.read_bag).

    Keys: path, size, profile, library, complete, summary (the file's own index was used), readable
    (at least the Header record was read), messages, expected_messages (from the Statistics record,
    None without one), start_ns, end_ns, duration_s, topics (list of dicts: topic, type, encoding,
    qos, count, expected, rate_hz, first_ns, last_ns), rig (the rig.yaml attachment is there),
    attachments (name, media_type, size), metadata (names), chunks, compression, problems.
    Raises BagError when the file cannot be opened or is not MCAP at all.
    """
    contents = BagContents()
    per: dict = {}  # channel id -> [count, first, last]
    for bm in read_bag(path, contents=contents):
        s = per.get(bm.channel.id)
        if s is None:
            per[bm.channel.id] = [1, bm.log_time, bm.log_time]
        else:
            s[0] += 1
            if bm.log_time < s[1]:
                s[1] = bm.log_time
            if bm.log_time > s[2]:
                s[2] = bm.log_time
    st = contents.statistics
    expected = dict(st.channel_message_counts) if st is not None else {}
    topics = []
    for cid, ch in sorted(contents.channels.items(), key=lambda kv: (kv[1].topic, kv[0])):
        count, first, last = per.get(cid, [0, None, None])
        schema = contents.schemas.get(ch.schema_id)
        span = (last - first) / 1e9 if count > 1 else 0.0
        topics.append({
            "topic": ch.topic, "type": schema.name if schema else "", "encoding": ch.message_encoding,
            "qos": _qos(ch), "count": count, "expected": expected.get(cid),
            "rate_hz": (count - 1) / span if span > 0 else None, "first_ns": first, "last_ns": last,
        })
    firsts = [t["first_ns"] for t in topics if t["first_ns"] is not None]
    lasts = [t["last_ns"] for t in topics if t["last_ns"] is not None]
    start, end = (min(firsts), max(lasts)) if firsts else (None, None)
    header = contents.header
    return {
        "path": str(path), "size": contents.size,
        "profile": header.profile if header else None, "library": header.library if header else None,
        "complete": contents.complete, "summary": contents.summary, "readable": header is not None,
        "messages": sum(t["count"] for t in topics),
        "expected_messages": st.message_count if st is not None else None,
        "start_ns": start, "end_ns": end, "duration_s": (end - start) / 1e9 if firsts else None,
        "topics": topics,
        "rig": RIG_ATTACHMENT in contents.attachments,
        "attachments": [{"name": n, "media_type": m, "size": s} for n, m, s, _ in contents.attachment_info],
        "metadata": sorted(contents.metadata),
        "chunks": contents.chunk_count, "compression": dict(contents.compression),
        "problems": list(contents.problems),
    }


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"


def _when(ns: int) -> str:
    if ns > 10**17:  # after 1973: a wall-clock stamp
        utc = datetime.fromtimestamp(ns / 1e9, tz=timezone.utc)
        return f"{ns / 1e9:.3f} s ({utc:%Y-%m-%d %H:%M:%S} UTC)"
    return f"{ns / 1e9:.3f} s"


def format_info(info: dict) -> str:
    """The readable table `voxel-carving info` prints (problems not included)."""
    lines = [f"file:        {info['path']} ({_size(info['size'])}, profile {info['profile'] or '-'}, "
             f"written by {info['library'] or '-'})"]
    n_prob = len(info["problems"])
    state = "complete" if info["complete"] else f"damaged or incomplete: {n_prob} problem(s), listed below"
    lines.append(f"status:      {state}")
    exp = info["expected_messages"]
    of = f" of {exp} listed in its summary" if exp is not None and exp != info["messages"] else ""
    comp = ", ".join(f"{k} x{v}" for k, v in sorted(info["compression"].items())) or "no chunks"
    lines.append(f"messages:    {info['messages']}{of} on {len(info['topics'])} topic(s); "
                 f"{info['chunks']} chunk(s) ({comp})")
    if info["start_ns"] is not None:
        lines.append(f"span:        {info['duration_s']:.3f} s, from {_when(info['start_ns'])} "
                     f"to {_when(info['end_ns'])}")
    others = [a for a in info["attachments"] if a["name"] != RIG_ATTACHMENT]
    lines.append(f"rig:         {'yes (' + RIG_ATTACHMENT + ' attached)' if info['rig'] else 'no ' + RIG_ATTACHMENT}")
    if others:
        shown = ", ".join(f"{a['name']} ({_size(a['size'])})" for a in others[:8])
        more = f", and {len(others) - 8} more" if len(others) > 8 else ""
        lines.append(f"attachments: {shown}{more}")
    if info["metadata"]:
        lines.append(f"metadata:    {', '.join(info['metadata'])}")
    if info["topics"]:
        start = info["start_ns"] or 0
        rows = [("topic", "type", "count", "rate Hz", "first s", "last s", "qos")]
        for t in info["topics"]:
            count = str(t["count"]) if t["expected"] in (None, t["count"]) else f"{t['count']}/{t['expected']}"
            rate = f"{t['rate_hz']:.2f}" if t["rate_hz"] is not None else "-"
            first = f"{(t['first_ns'] - start) / 1e9:.3f}" if t["first_ns"] is not None else "-"
            last = f"{(t['last_ns'] - start) / 1e9:.3f}" if t["last_ns"] is not None else "-"
            typ = t["type"] or f"? ({t['encoding']})"
            if t["encoding"] not in ("cdr", "") and t["type"]:
                typ += f" ({t['encoding']})"
            rows.append((t["topic"], typ, count, rate, first, last, t["qos"]))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        right = {2, 3, 4, 5}
        for r in rows:
            lines.append("  ".join(c.rjust(w) if i in right else c.ljust(w)
                                   for i, (c, w) in enumerate(zip(r, widths))).rstrip())
        if any(t["expected"] not in (None, t["count"]) for t in info["topics"]):
            lines.append("(count: read/listed in the summary)")
    return "\n".join(lines)


def run_info(args) -> int:
    """Print the table and each problem in one line; 0 when anything was readable, 2 otherwise."""
    try:
        info = bag_info(args.bag)
    except BagError as e:
        print(f"voxel-carving info: error: {e}", file=sys.stderr)
        return 2
    if not info["readable"]:
        why = info["problems"][0] if info["problems"] else f"{args.bag}: no MCAP records"
        print(f"voxel-carving info: error: {why}", file=sys.stderr)
        return 2
    if getattr(args, "json", False):
        print(json.dumps(info, indent=2))
        return 0
    print(format_info(info))
    if info["problems"]:
        print("problems:")
        for line in info["problems"]:
            print(f"  {line}")
    return 0


def add_parser(subparsers) -> None:
    """Register `info` on the voxel-carving subcommand parsers."""
    p = subparsers.add_parser("info", help="topics, counts, rates, time span and attachments of an MCAP bag "
                                           "(and what of it is damaged)")
    p.add_argument("bag", help="an .mcap file (ros2 bag record -s mcap, or written by voxel-carving)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON instead of a table")
    p.set_defaults(func=run_info)
