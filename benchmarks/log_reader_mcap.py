"""Our RunLogReader against mcap-python's reader, on the same run logs (issue #14).

Writes a simulated leg (the rates of a real run: ``benchmarks/log_size.py``'s
``write_leg``: IMU 200 Hz in 1 s blocks, table status + CAN 100 Hz, GPS 1 Hz, nav
10 Hz, raw serial, a flush every 0.5 s of log time), or takes an existing log
(``--log``, e.g. a leg of ``bench run --virtual``), then:

a) complete log: wall and CPU time (``time.process_time``: all threads) of reading
   (i) the review topics (/nav/solution, /gps/fix, /events, /table/state) and
   (ii) all topics, with ours (``read_chunks`` by the chunk index into numpy
   columns, as ``bench report`` does; ``columns`` / ``messages`` streaming) and
   mcap-python (``SeekingReader.iter_messages`` raw bytes; ``iter_decoded_messages``
   with ``mcap_protobuf``'s ``DecoderFactory``; raw bytes + our wire decoder). Also
   the summary / chunk-index lookup alone (ours ``_indexed_chunks`` vs
   ``SeekingReader.get_summary`` + the selection ``iter_messages`` does), with a
   check that both pick the same chunks.
b) the log cut at a few byte offsets: messages each reader returns (and the number a
   reader that stops at the last complete chunk should return, from the complete
   file's chunk index), and what mcap-python raises.

Each timed case runs ``--repeat`` times (default 3); the median is shown. The page
cache is warm (the log was just written or read).

    .venv/bin/python benchmarks/log_reader_mcap.py [--duration 2h] [--log LEG.mcap] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mcap.reader import NonSeekingReader, SeekingReader, make_reader  # noqa: E402
from mcap.stream_reader import breakup_chunk  # noqa: E402
from mcap.records import Chunk, Message  # noqa: E402
from mcap.data_stream import ReadDataStream  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory  # noqa: E402

from bench.log import RunLogReader  # noqa: E402
from bench.log.columns import decode_columns, wire_layout  # noqa: E402
from bench.log.schema import TOPIC_EVENTS, TOPIC_GPS_FIX, TOPIC_NAV_SOLUTION, TOPIC_TABLE_STATE  # noqa: E402

REVIEW = [TOPIC_NAV_SOLUTION, TOPIC_GPS_FIX, TOPIC_EVENTS, TOPIC_TABLE_STATE]
# The columns bench report asks for (bench/review/report.py read_leg_errors; GPS as LocationFix columns).
REPORT_FIELDS = {TOPIC_NAV_SOLUTION: ["time_s", "position_error_horizontal_m", "position_error_north_m",
                                     "position_error_east_m", "vel_east_mps", "vel_north_mps", "heading_rad",
                                     "table_angle_rad", "lat_rad", "ship_heading_error_rad"],
                 TOPIC_GPS_FIX: ["velocity_x", "velocity_y", "quality_invalid", "latitude", "longitude"]}
CUTS = [("30 %", 0.30), ("70 %", 0.70), ("end - 100 B", None)]


def parse_duration(text: str) -> int:
    text = text.strip().lower()
    for suffix, scale in (("h", 3600), ("min", 60), ("m", 60), ("s", 1)):
        if text.endswith(suffix):
            return int(float(text[: -len(suffix)]) * scale)
    return int(text)


# ----------------------------------------------------------------------------- readers
# Each returns the number of messages it handed out (the same work for every reader).
def ours_read_chunks(path, topics, fields=None):
    reader = RunLogReader(path)
    n = sum(len(batch) for batches in reader.read_chunks(topics, fields) for batch in batches)
    return n, reader.report


def ours_columns_or_messages(path, topics):
    """Streaming passes (every record walked): numpy columns where the schema is flat,
    protobuf objects for the rest (GPS fixes, events, table state)."""
    reader = RunLogReader(path)
    flat = {t for t in topics if t in (TOPIC_NAV_SOLUTION,)}
    n = sum(1 for _ in reader.columns(sorted(flat))) if flat else 0
    rest = [t for t in topics if t not in flat]
    n += sum(1 for _ in reader.messages(rest)) if rest else 0
    return n, reader.report


def ours_messages(path, topics):
    reader = RunLogReader(path)
    return sum(1 for _ in reader.messages(topics)), reader.report


def mcap_raw(path, topics, *, log_time_order=True, validate_crcs=False):
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=validate_crcs)
        n = 0
        for _schema, _channel, message in reader.iter_messages(topics=topics, log_time_order=log_time_order):
            bytes(message.data)  # touch the payload
            n += 1
    return n, None


def mcap_decoded(path, topics, *, log_time_order=False, validate_crcs=True):
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=validate_crcs, decoder_factories=[DecoderFactory()])
        n = sum(1 for _ in reader.iter_decoded_messages(topics=topics, log_time_order=log_time_order))
    return n, None


def mcap_raw_our_columns(path, topics, fields=None):
    """mcap-python for the container, our wire decoder per message (numpy columns)
    where the schema is flat, protobuf decoding for the rest."""
    factory, plans = DecoderFactory(), {}
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        n = 0
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=False):
            plan = plans.get(channel.id)
            if plan is None:
                layout = wire_layout(schema, (fields or {}).get(channel.topic))
                plan = plans[channel.id] = (("columns", layout) if layout is not None else
                                            ("proto", factory.decoder_for(channel.message_encoding, schema)))
            if plan[0] == "columns":
                decode_columns(message.data, plan[1])
            elif plan[1] is not None:
                plan[1](message.data)
            n += 1
    return n, None


def ours_index(path, topics):
    indexed = RunLogReader(path)._indexed_chunks(set(topics))  # private: the code issue #14 is about
    return sorted(indexed.offsets), indexed.skipped


def mcap_index(path, topics):
    """What SeekingReader.iter_messages does before reading a chunk (reader.py
    ``_chunks_matching_topics``), on the public Summary."""
    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
    wanted = {cid for cid, ch in summary.channels.items() if ch.topic in topics}
    picked = [ci.chunk_start_offset for ci in summary.chunk_indexes
              if not ci.message_index_offsets or wanted & ci.message_index_offsets.keys()]
    return sorted(picked), len(summary.chunk_indexes) - len(picked)


def timed(fn, repeat: int) -> dict:
    walls, cpus, result = [], [], None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return {"wall_s": statistics.median(walls), "cpu_s": statistics.median(cpus), "result": result}


# ----------------------------------------------------------------------------- cases
def complete_cases(path: Path, repeat: int) -> list[dict]:
    cases = [
        ("review", "ours read_chunks (index, numpy cols)", lambda: ours_read_chunks(path, REVIEW, REPORT_FIELDS)),
        ("review", "ours read_chunks (index, no fields)", lambda: ours_read_chunks(path, REVIEW)),
        ("review", "ours columns()+messages() (scan)", lambda: ours_columns_or_messages(path, REVIEW)),
        ("review", "mcap iter_messages raw (default)", lambda: mcap_raw(path, REVIEW)),
        ("review", "mcap iter_messages raw, file order+crc",
         lambda: mcap_raw(path, REVIEW, log_time_order=False, validate_crcs=True)),
        ("review", "mcap iter_decoded_messages (protobuf)", lambda: mcap_decoded(path, REVIEW)),
        ("review", "mcap raw + our decode_columns", lambda: mcap_raw_our_columns(path, REVIEW, REPORT_FIELDS)),
        ("all", "ours read_chunks (numpy cols)", lambda: ours_read_chunks(path, ALL_TOPICS)),
        ("all", "ours messages() (protobuf)", lambda: ours_messages(path, None)),
        ("all", "mcap iter_messages raw (default)", lambda: mcap_raw(path, None)),
        ("all", "mcap iter_messages raw, file order+crc",
         lambda: mcap_raw(path, None, log_time_order=False, validate_crcs=True)),
        ("all", "mcap iter_decoded_messages (protobuf)", lambda: mcap_decoded(path, None)),
        ("all", "mcap raw + our decode_columns", lambda: mcap_raw_our_columns(path, None)),
        ("index", "ours _indexed_chunks (review)", lambda: ours_index(path, REVIEW)),
        ("index", "mcap get_summary + topic match (review)", lambda: mcap_index(path, REVIEW)),
    ]
    out = []
    for group, name, fn in cases:
        t = timed(fn, repeat)
        row = {"group": group, "case": name, "wall_s": round(t["wall_s"], 4), "cpu_s": round(t["cpu_s"], 4)}
        if group == "index":
            offsets, skipped = t["result"]
            row.update(chunks_picked=len(offsets), chunks_skipped=skipped, _offsets=offsets)
        else:
            n, report = t["result"]
            row["messages"] = n
            if report is not None:
                row["chunks_skipped"] = report.chunks_skipped
        out.append(row)
        print(f"  {group:6} {name:42} {row['wall_s']:8.3f} s wall {row['cpu_s']:8.3f} s cpu", file=sys.stderr)
    ours_off = next(r for r in out if r["case"].startswith("ours _indexed"))
    mcap_off = next(r for r in out if r["case"].startswith("mcap get_summary"))
    same = ours_off.pop("_offsets") == mcap_off.pop("_offsets")
    ours_off["same_chunks_as_mcap"] = mcap_off["same_chunks_as_mcap"] = same
    return out


def chunk_ends_and_counts(path: Path) -> list[tuple[int, int]]:
    """(end offset, messages) per chunk of a complete file, from mcap-python's summary."""
    out = []
    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            n = sum(isinstance(r, Message) for r in breakup_chunk(chunk))
            out.append((ci.chunk_start_offset + ci.chunk_length, n))
    return out


def _attempt(fn) -> dict:
    """Messages handed out before the reader stopped, and how it stopped."""
    n, outcome = 0, "ok"
    w0 = time.perf_counter()
    try:
        for _ in fn():
            n += 1
    except Exception as exc:
        outcome = f"{type(exc).__module__}.{type(exc).__name__}: {str(exc)[:90]}"
        tb = traceback.extract_tb(exc.__traceback__)[-1]
        outcome += f" (at {Path(tb.filename).name}:{tb.lineno})"
    return {"messages": n, "outcome": outcome, "wall_s": round(time.perf_counter() - w0, 3)}


def truncated_cases(path: Path, tmp: Path) -> list[dict]:
    data_size = path.stat().st_size
    chunks = chunk_ends_and_counts(path)
    out = []
    for label, fraction in CUTS:
        cut = int(data_size * fraction) if fraction is not None else data_size - 100
        cut_path = tmp / f"cut_{cut}.mcap"
        with open(path, "rb") as src, open(cut_path, "wb") as dst:
            dst.write(src.read(cut))
        expected = sum(n for end, n in chunks if end <= cut)

        reader = RunLogReader(cut_path)
        w0 = time.perf_counter()
        report = reader.scan()
        scan_s = time.perf_counter() - w0
        w0 = time.perf_counter()
        n_review, review_report = ours_read_chunks(cut_path, REVIEW, REPORT_FIELDS)
        review_s = time.perf_counter() - w0
        ours = {"scan_messages": report.messages, "readable_bytes": report.readable_bytes,
                "complete": report.complete, "stop_reason": report.stop_reason, "scan_wall_s": round(scan_s, 3),
                "read_chunks_review_messages": n_review, "read_chunks_review_wall_s": round(review_s, 3),
                "review_by_topic": {t: report.messages_by_topic.get(t, 0) for t in REVIEW}}

        def seeking(**kw):
            def run():
                f = open(cut_path, "rb")
                try:
                    yield from (m for _s, _c, m in make_reader(f, **kw).iter_messages())
                finally:
                    f.close()
            return run

        def nonseeking(validate_crcs, topics=None):
            def run():
                with open(cut_path, "rb") as f:
                    yield from (m for _s, _c, m in NonSeekingReader(f, validate_crcs=validate_crcs)
                                .iter_messages(topics=topics, log_time_order=False))
            return run

        def summary():
            with open(cut_path, "rb") as f:
                yield make_reader(f).get_summary()

        mcap = {
            "get_summary": _attempt(summary),
            "SeekingReader.iter_messages()": _attempt(seeking()),
            "SeekingReader.iter_messages(file order)": _attempt(
                lambda: (m for _s, _c, m in _seeking_file_order(cut_path))),
            "NonSeekingReader(file order)": _attempt(nonseeking(False)),
            "NonSeekingReader(file order, crc)": _attempt(nonseeking(True)),
            "NonSeekingReader(review, file order, crc)": _attempt(nonseeking(True, REVIEW)),
            "NonSeekingReader(log-time order)": _attempt(
                lambda: (m for _s, _c, m in _nonseeking_sorted(cut_path))),
        }
        out.append({"cut": label, "offset": cut, "of_bytes": data_size, "expected_messages": expected,
                    "ours": ours, "mcap": mcap})
        os.unlink(cut_path)
    return out


def _seeking_file_order(path):
    with open(path, "rb") as f:
        yield from SeekingReader(f).iter_messages(log_time_order=False)


def _nonseeking_sorted(path):
    with open(path, "rb") as f:
        yield from NonSeekingReader(f).iter_messages(log_time_order=True)


ALL_TOPICS: list[str] = []


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", default="2h", help="simulated leg length, e.g. 2h, 30min, 600 (default 2h)")
    parser.add_argument("--log", type=Path, help="an existing run log (.mcap) instead of writing one")
    parser.add_argument("--repeat", type=int, default=3, help="runs per timed case (median; default 3)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="log_reader_mcap-") as tmp_name:
        tmp = Path(tmp_name)
        if args.log is not None:
            path, written = args.log, None
        else:
            from benchmarks.log_size import write_leg  # the same synthetic leg as the log-size benchmark

            path = tmp / "leg.mcap"
            print(f"writing a {args.duration} leg ...", file=sys.stderr)
            written = write_leg(path, parse_duration(args.duration), raw_serial=True)
        ALL_TOPICS[:] = sorted(RunLogReader(path).topics())
        print(f"log {path}: {path.stat().st_size / 1e6:.1f} MB, topics {ALL_TOPICS}", file=sys.stderr)
        complete = complete_cases(path, args.repeat)
        truncated = truncated_cases(path, tmp)

    result = {"log": str(args.log) if args.log else f"synthetic {args.duration} leg (benchmarks/log_size.py)",
              "bytes": written["bytes"] if written else path.stat().st_size, "repeat": args.repeat,
              "versions": _versions(), "complete": complete, "truncated": truncated}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{result['log']}: {result['bytes'] / 1e6:.1f} MB; median of {args.repeat}; {result['versions']}")
    print(f"\n{'topics':7}{'reader':44}{'wall s':>8}{'cpu s':>8}{'messages':>10}  notes")
    for r in complete:
        notes = []
        if "chunks_skipped" in r:
            notes.append(f"chunks skipped {r['chunks_skipped']}")
        if "chunks_picked" in r:
            notes.append(f"chunks picked {r['chunks_picked']}, same as the other: {r['same_chunks_as_mcap']}")
        print(f"{r['group']:7}{r['case']:44}{r['wall_s']:8.3f}{r['cpu_s']:8.3f}{r.get('messages', ''):>10}  "
              + "; ".join(notes))
    for t in truncated:
        o = t["ours"]
        print(f"\ncut at {t['cut']} (byte {t['offset']:,} of {t['of_bytes']:,}); messages in the chunks before the "
              f"cut: {t['expected_messages']}")
        print(f"  ours scan()                                   {o['scan_messages']:>8} msgs {o['scan_wall_s']:6.2f} s"
              f"  readable {o['readable_bytes']:,} B, {o['stop_reason']!r}")
        print(f"  ours read_chunks(review)                      {o['read_chunks_review_messages']:>8} msgs "
              f"{o['read_chunks_review_wall_s']:6.2f} s  {o['review_by_topic']}")
        for name, m in t["mcap"].items():
            print(f"  mcap {name:41} {m['messages']:>8} msgs {m['wall_s']:6.2f} s  {m['outcome']}")
    return 0


def _versions() -> dict:
    from importlib.metadata import version

    return {p: version(p) for p in ("mcap", "mcap-protobuf-support", "protobuf", "zstandard", "numpy")}


if __name__ == "__main__":
    raise SystemExit(main())
