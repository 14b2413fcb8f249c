"""`voxel-carving record`: live topics into a rosbag2-compatible MCAP file (like `ros2 bag record -s mcap`).

Data flow: raw subscriptions (the callback gets the CDR bytes, nothing is deserialised) only put
(bytes, topic, type, receive time, publish time) on a queue bounded in bytes; a writer thread takes
them off and writes them with `bag.BagWriter` (chunks, compression, statistics, summary). When the
queue is full a message is dropped, counted per topic and logged (rate-limited), never silently. The
writer finishes the current chunk at least every `flush_interval` seconds, so a recorder killed with
SIGKILL loses at most about the last second; `stop()` drains the queue and closes the file with its
summary.

QoS follows the publishers, as rosbag2 does: best_effort if any publisher offers best_effort (a
reliable subscription never matches a best-effort camera), transient_local when every publisher
offers it (so latched topics such as /tf_static are caught), and the publishers' profiles go into
the channel's `offered_qos_profiles` metadata so `ros2 bag play` offers the same again.
"""
from __future__ import annotations

import argparse
import collections
import functools
import os
import signal
import sys
import threading
import time
from pathlib import Path

import rclpy
import yaml
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag import COMPRESSION, BagError, BagWriter, schema_text
from ..errors import InputError
from ..outputs import OutputError, make_parent, remove_folders
from .msgtypes import message_class, qos_metadata

# what a queued message costs beside its bytes (the bytes object, its tuple, the deque's slot), so that
# the queue's bound holds for many small messages too
QUEUED_OVERHEAD = 200

PROG = "voxel-carving record"
# benchmarks/bench_record.py, 8x 640x480 rgb8 at 30 Hz (221 MB/s) with sensor noise, 2 cores, 30 s: none keeps
# up (peak queue < 50 MB); lz4 saves ~5 % on noisy images and falls behind (drops); zstd drops from the start.
DEFAULT_COMPRESSION = "none"
DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024
DEFAULT_QUEUE_BYTES = 512 * 1024 * 1024
IMPLICIT_EXCLUDED = ("/rosout", "/parameter_events")  # recorded only when named


class Recorder(Node):
    """Records `topics` (or, with `all_topics`, every topic discovered, re-checked every
    `discovery_period` s) into `output`. Named topics that do not exist yet are subscribed once a
    publisher appears. Call `stop()` to finish the file; it returns the summary dict."""

    def __init__(self, output, topics=(), *, all_topics: bool = False, compression: str = DEFAULT_COMPRESSION,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, max_queue_bytes: int = DEFAULT_QUEUE_BYTES,
                 flush_interval: float = 1.0, discovery_period: float = 0.5, depth: int = 100,
                 report=None, node_name: str = "voxel_carving_recorder", **node_kwargs):
        """`report(line)` receives one line per topic that cannot be recorded (default: the logger)."""
        if compression not in COMPRESSION:
            raise BagError(f"--compression: expected none, lz4 or zstd, got {compression!r}")
        if int(chunk_size) <= 0:
            raise BagError(f"--chunk-size: expected a positive number of bytes, got {chunk_size!r}")
        super().__init__(node_name, **node_kwargs)
        self.topics = [self._resolve(t) for t in topics]
        self.writer = BagWriter(output, compression=compression, chunk_size=int(chunk_size))
        self.path = Path(output)
        self.all_topics = bool(all_topics)
        self.depth = int(depth)
        self.max_queue_bytes = int(max_queue_bytes)
        self.flush_interval = float(flush_interval)
        self._report = report or (lambda line: self.get_logger().warning(line))

        self._subs: dict = {}          # topic -> Subscription
        self._types: dict = {}         # topic -> type name
        self._qos: dict = {}           # topic -> QoSProfile subscribed with
        self._meta: dict = {}          # topic -> offered_qos_profiles YAML (all publishers at subscription)
        self._skipped: dict = {}       # topic -> reason (reported once)
        self._unmatched: dict = {}  # topic -> why a later publisher's messages are not recorded
        self.received = collections.Counter()
        self.drops = collections.Counter()
        self.written = collections.Counter()
        self.written_bytes = collections.Counter()
        self.error: str | None = None  # first writer failure (disk full, ...)

        self._queue: collections.deque = collections.deque()
        self._queued_bytes = 0
        self.peak_queue_bytes = 0
        self._cond = threading.Condition()
        self._accepting = True
        self._closing = False
        self._summary = None
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self._thread.start()

        self._discover()
        self._timer = self.create_timer(float(discovery_period), self._discover)

    # --- discovery and subscriptions -------------------------------------------------------------------
    def _resolve(self, topic: str) -> str:
        try:
            return self.resolve_topic_name(topic)
        except Exception:  # noqa: BLE001 (rclpy raises RuntimeError or InvalidTopicNameException)
            raise InputError(f"--topics: {topic!r} is not a valid topic name") from None

    def _wanted(self, names_and_types) -> list:
        if self.all_topics:
            named = set(self.topics)
            return [(t, ty) for t, ty in names_and_types if t in named or t not in IMPLICIT_EXCLUDED]
        known = dict(names_and_types)
        return [(t, known[t]) for t in self.topics if t in known]

    def _discover(self) -> None:
        if not self._accepting:
            return
        for topic, types in self._wanted(self.get_topic_names_and_types()):
            if topic in self._subs:
                self._check_late_publishers(topic)
            elif topic not in self._skipped:
                self._subscribe(topic, types)

    def _skip(self, topic: str, why: str) -> None:
        self._skipped[topic] = why
        self._report(f"{topic}: not recorded: {why}")

    def _subscribe(self, topic: str, types) -> None:
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:
            return  # only subscribers so far: the QoS to use is unknown; look again next round
        type_name = types[0]
        if len(types) > 1:
            self._report(f"{topic}: published with several types ({', '.join(types)}); recording {type_name}")
        cls = message_class(type_name)
        if cls is None:
            self._skip(topic, f"type {type_name} is not installed (its Python package is missing)")
            return
        try:
            schema_text(type_name)  # the writer needs the .msg text; find out now rather than in the thread
        except BagError as e:
            self._skip(topic, str(e))
            return
        offered = [i.qos_profile for i in infos]
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.depth)
        qos.reliability = (ReliabilityPolicy.BEST_EFFORT
                           if any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered)
                           else ReliabilityPolicy.RELIABLE)
        qos.durability = (DurabilityPolicy.TRANSIENT_LOCAL
                          if all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
                          else DurabilityPolicy.VOLATILE)
        meta = yaml.safe_dump([p for q in offered for p in yaml.safe_load(qos_metadata(q))], sort_keys=False)
        try:
            sub = self.create_subscription(cls, topic, functools.partial(self._on_message, topic), qos, raw=True)
        except Exception as e:  # noqa: BLE001 (rclpy refuses: bad name, type support missing)
            self._skip(topic, f"cannot subscribe ({type(e).__name__}: {e})")
            return
        self._meta[topic], self._types[topic], self._qos[topic], self._subs[topic] = meta, type_name, qos, sub
        rel = "best_effort" if qos.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable"
        dur = "transient_local" if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL else "volatile"
        self.get_logger().info(f"recording {topic} [{type_name}] ({rel}, {dur})")

    def _check_late_publishers(self, topic: str) -> None:
        """A publisher that appears after the topic was subscribed and can never match that subscription
        (best_effort against reliable, volatile against transient_local) is not recorded: say so, once,
        and keep it for the summary."""
        if topic in self._unmatched:
            return
        qos = self._qos[topic]
        offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
        why = None
        if qos.reliability == ReliabilityPolicy.RELIABLE and any(
                q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered):
            why = "a best_effort publisher appeared after the topic was subscribed reliable"
        elif qos.durability == DurabilityPolicy.TRANSIENT_LOCAL and any(
                q.durability == DurabilityPolicy.VOLATILE for q in offered):
            why = "a volatile publisher appeared after the topic was subscribed transient_local"
        if why:
            self._unmatched[topic] = f"{why}; its messages are not recorded (restart the recording to include it)"
            self._report(f"{topic}: {self._unmatched[topic]}")

    @property
    def subscribed(self) -> dict:
        """topic -> type name of every topic being recorded."""
        return dict(self._types)

    @property
    def skipped(self) -> dict:
        return dict(self._skipped)

    # --- executor side: enqueue only --------------------------------------------------------------------
    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        # `info` takes no default: rclpy passes the message info only to a callback that cannot be called
        # with the message alone (with a default, every log_time was the executor's, not the arrival's)
        if not self._accepting:
            return
        log_time = info.get("received_timestamp") or time.time_ns()  # as rosbag2: received, then sent
        pub_time = info.get("source_timestamp") or log_time
        n = len(data) + QUEUED_OVERHEAD
        self.received[topic] += 1
        with self._cond:
            if self.error is None and self._queued_bytes + n <= self.max_queue_bytes:
                self._queue.append((data, topic, self._types[topic], log_time, pub_time))
                self._queued_bytes += n
                if self._queued_bytes > self.peak_queue_bytes:
                    self.peak_queue_bytes = self._queued_bytes
                self._cond.notify()
                return
            self.drops[topic] += 1
            why = (f"the writer failed ({self.error})" if self.error is not None else
                   f"the write queue is full ({self._queued_bytes / 2**20:.0f} of "
                   f"{self.max_queue_bytes / 2**20:.0f} MiB)")
        self.get_logger().error(f"dropping messages: {why}; {sum(self.drops.values())} dropped so far "
                                f"(latest on {topic})", throttle_duration_sec=1.0)

    # --- writer thread -----------------------------------------------------------------------------------
    def _write_loop(self) -> None:
        last_flush = time.monotonic()
        dirty = False
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    wait = self.flush_interval - (time.monotonic() - last_flush) if dirty else None
                    if wait is not None and wait <= 0:
                        break
                    self._cond.wait(wait if wait is not None else 0.5)
                if not self._queue and self._closing:
                    return
                item = self._queue.popleft() if self._queue else None
            if item is not None:
                data, topic, type_name, log_time, pub_time = item
                ok = False
                if self.error is None:
                    try:
                        self.writer.write(topic, type_name, data, log_time, pub_time, qos=self._meta.get(topic))
                        self.written[topic] += 1
                        self.written_bytes[topic] += len(data)
                        ok = dirty = True
                    except Exception as e:  # noqa: BLE001 (disk full, ...: stop writing, keep counting)
                        self._fail(e)
                with self._cond:
                    self._queued_bytes -= len(data) + QUEUED_OVERHEAD
                    if not ok:
                        self.drops[topic] += 1
            if dirty and time.monotonic() - last_flush >= self.flush_interval:
                self._flush()
                dirty = False
                last_flush = time.monotonic()

    def _flush(self) -> None:
        if self.error is None:
            try:
                self.writer.flush()
            except Exception as e:  # noqa: BLE001
                self._fail(e)

    def _fail(self, e: Exception) -> None:
        if self.error is None:
            self.error = f"{type(e).__name__}: {e}"
            self.get_logger().error(f"writing {self.path} failed: {self.error}; recording stopped, "
                                    "further messages are counted as dropped")

    # --- stop --------------------------------------------------------------------------------------------
    def stop(self) -> dict:
        """Stop receiving, write out everything queued, close the file (summary, statistics); idempotent."""
        if self._summary is not None:
            return self._summary
        self._accepting = False
        duration = time.monotonic() - self._t0
        try:
            self.destroy_timer(self._timer)
            for sub in self._subs.values():
                self.destroy_subscription(sub)
        except Exception:  # noqa: BLE001 (context already shut down)
            pass
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join()
        try:
            self.writer.close()
        except Exception as e:  # noqa: BLE001
            self._fail(e)
        topics = {t: {"type": self._types[t], "messages": self.written[t], "bytes": self.written_bytes[t],
                      "received": self.received[t], "drops": self.drops[t]} for t in self._types}
        self._summary = {
            "path": str(self.path),
            "duration_s": duration,
            "messages": sum(self.written.values()),
            "bytes": sum(self.written_bytes.values()),
            "drops": sum(self.drops.values()),
            "file_bytes": self.path.stat().st_size if self.path.exists() else 0,
            "peak_queue_bytes": self.peak_queue_bytes,
            "topics": topics,
            "skipped": dict(self._skipped),
            "unmatched": dict(self._unmatched),
            "missing": [t for t in self.topics if t not in self._types and t not in self._skipped],
            "error": self.error,
        }
        return self._summary


# --- command line ----------------------------------------------------------------------------------------
def _options(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap", help="MCAP file to write")
    p.add_argument("--topics", nargs="+", default=[], metavar="T", help="topics to record")
    p.add_argument("--all", action="store_true",
                   help="record every topic, also those that appear later (not /rosout, /parameter_events "
                        "unless named)")
    p.add_argument("--compression", default=DEFAULT_COMPRESSION, metavar="none|lz4|zstd",
                   help=f"chunk compression (default {DEFAULT_COMPRESSION})")
    p.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE, metavar="BYTES",
                   help=f"chunk size before compression (default {DEFAULT_CHUNK_SIZE})")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--max-queue-mb", type=float, default=DEFAULT_QUEUE_BYTES / 2**20, metavar="MB",
                   help="write queue bound; messages beyond it are dropped and counted (default 512)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace OUT.mcap if it exists, once the new recording holds a message (until then it "
                        "is written beside it as NAME.partial-PID.mcap, and the old file stays)")
    return p


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register `record` on the main CLI's subparsers."""
    p = subparsers.add_parser("record", help="record live topics into a rosbag2-compatible MCAP file",
                              description="Record live ROS 2 topics (raw CDR) into an MCAP file that "
                                          "`ros2 bag play -s mcap` plays. Stops on Ctrl-C, SIGTERM or --duration.")
    _options(p)
    p.set_defaults(func=run_record)
    return p


def _error(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 2


def _check(args) -> str | None:
    if not args.topics and not args.all:
        return "no topics: give --topics T ... or --all"
    if args.compression not in COMPRESSION:
        return f"--compression: expected none, lz4 or zstd, got {args.compression!r}"
    if args.chunk_size <= 0:
        return f"--chunk-size: expected a positive number of bytes, got {args.chunk_size}"
    if args.duration is not None and not args.duration > 0:
        return f"--duration: expected a positive number of seconds, got {args.duration}"
    if not args.max_queue_mb > 0:
        return f"--max-queue-mb: expected a positive size, got {args.max_queue_mb}"
    out = Path(args.output)
    if out.is_dir():
        return f"{out}: is a directory (give a file name such as {out / 'recording.mcap'})"
    if out.exists() and not args.overwrite:
        return f"{out}: exists (choose another name or give --overwrite)"
    # the folder may not exist yet (run_record makes it): the nearest one that does must be writable
    parent = next((a for a in (out.absolute().parent, *out.absolute().parents) if a.exists()), Path("/"))
    if parent.is_dir() and not os.access(parent, os.W_OK):
        return f"{out}: cannot write: folder {parent} is not writable"
    return None


def run_record(args) -> int:
    """The `record` command: spin until SIGINT, SIGTERM or --duration, then finish the file and summarise.
    A missing output folder is made (as process and reconstruct make theirs), and taken away again
    when no recording is left in it (nothing recorded, or the recorder failed to start)."""
    bad = _check(args)
    if bad:
        return _error(bad)
    # '..' resolved as make_parent resolves it: 'new/../kept/x.mcap' is written in kept/, which exists, not
    # through a 'new' nobody makes
    out = Path(os.path.normpath(args.output))
    try:
        made = make_parent(out, out)
    except OutputError as e:
        return _error(str(e))
    try:
        return _record(args, out)
    finally:
        if not out.exists():
            remove_folders(made)


def _record(args, out: Path) -> int:
    from rclpy.signals import SignalHandlerOptions

    ctx = Context()
    rclpy.init(context=ctx, args=[], signal_handler_options=SignalHandlerOptions.NO)  # (our options, not ROS's)
    stop = threading.Event()
    received = []

    def on_signal(signum, _frame):
        received.append(signal.Signals(signum).name)
        stop.set()

    old = {}
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, on_signal)
    rec = ex = None
    # an existing OUT (--overwrite) is replaced only by a recording that holds something: until then,
    # and after a crash, the new one is its own file beside it and the old one is intact
    written = out.with_name(f"{out.stem}.partial-{os.getpid()}{out.suffix}") if out.exists() else out
    try:
        try:
            rec = Recorder(written, args.topics, all_topics=args.all, compression=args.compression,
                           chunk_size=args.chunk_size, max_queue_bytes=int(args.max_queue_mb * 2**20),
                           context=ctx, report=lambda line: print(f"warning: {line}", file=sys.stderr))
        except OSError as e:
            return _error(f"{args.output}: cannot write ({e.strerror or e})")
        except ValueError as e:  # BagError too
            return _error(str(e))
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(rec)
        what = "all topics" if args.all else ", ".join(rec.topics)
        print(f"recording {what} into {args.output} (compression: {args.compression}); Ctrl-C to stop", file=sys.stderr)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        try:
            while not stop.is_set() and ctx.ok() and (deadline is None or time.monotonic() < deadline):
                ex.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        summary = rec.stop()
    finally:
        if ex is not None:
            ex.shutdown(timeout_sec=1.0)
        if rec is not None:
            rec.stop()
            rec.destroy_node()
        if ctx.ok():
            rclpy.shutdown(context=ctx)
        for s, h in old.items():
            signal.signal(s, h)
    code, note = settle(written, out, summary)
    print_summary(summary, why=received[0] if received else ("--duration" if args.duration else "shutdown"))
    if note:
        print(f"  {note}")
    return code


def settle(written: Path, out: Path, summary: dict) -> tuple[int, str]:
    """Put the finished recording `written` where it belongs, `out` (the two differ when `out` existed):
    the exit code and what was done, when it is not the plain case. Nothing recorded: no file is left and
    an old `out` is untouched (exit 2); a writer failure keeps both files (exit 1)."""
    if summary["error"]:
        return 1, ("" if written == out else f"the recording stays in {written}; {out} is left as it was")
    if not summary["messages"]:
        written.unlink(missing_ok=True)
        return 2, "nothing written" + ("" if written == out else f"; {out} is left as it was")
    if written != out:
        os.replace(written, out)
        summary["path"] = str(out)
    return 0, ""


def print_summary(s: dict, why: str = "", out=None, max_rows: int = 20) -> None:
    out = out or sys.stdout
    p = functools.partial(print, file=out)
    if s["messages"] or s["error"]:
        p(f"wrote {s['path']}: {s['messages']} messages on {len(s['topics'])} topics, {s['bytes'] / 1e6:.1f} MB "
          f"of messages in {s['duration_s']:.1f} s ({s['file_bytes'] / 1e6:.1f} MB on disk)"
          + (f", stopped by {why}" if why else ""))
    else:
        p(f"no messages were recorded in {s['duration_s']:.1f} s" + (f", stopped by {why}" if why else ""))
    rows = sorted(s["topics"].items(), key=lambda kv: -kv[1]["bytes"])
    if rows:
        w = min(max(len(t) for t, _ in rows), 48)
        p(f"  {'topic':<{w}}  {'messages':>8}  {'MB':>8}  {'drops':>6}  type")
        for t, r in rows[:max_rows]:
            p(f"  {t:<{w}}  {r['messages']:>8}  {r['bytes'] / 1e6:>8.1f}  {r['drops']:>6}  {r['type']}")
        if len(rows) > max_rows:
            rest = rows[max_rows:]
            p(f"  ... {len(rest)} more topics, {sum(r['messages'] for _, r in rest)} messages")
    if s["drops"]:
        p(f"  DROPPED {s['drops']} messages (write queue full or writer failed; see the log above)")
    for t, why_skipped in sorted(s["skipped"].items()):
        p(f"  {t}: not recorded: {why_skipped}")
    for t in s["missing"]:
        p(f"  {t}: not recorded: no publisher appeared")
    for t, why_unmatched in sorted(s.get("unmatched", {}).items()):
        p(f"  {t}: {why_unmatched}")
    if s["error"]:
        p(f"  ERROR: {s['error']}")


def main(argv=None) -> int:
    """`python -m voxel_carving_ros.ros.recorder -o OUT.mcap --topics ...` (same options as the CLI)."""
    return run_record(_options(argparse.ArgumentParser(prog=PROG)).parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
