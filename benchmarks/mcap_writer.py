"""CPU per message of the run log's MCAP writer (bench/log/mcap_file.py) against mcap-python's Writer.

Takes a leg's log (its messages, channels and schemas, as written), writes the same calls through
both writers into memory with RunLogWriter's options (4 MiB zstd chunks, every index) and a flush
each ``--flush-every`` messages (the flusher's once a second, ~8 messages a simulated second on a
200 Hz leg), and reports, per writer, the median over ``--repeat`` passes of the CPU time
(``time.process_time``) and wall time per message: all of it, and its CPU split into the
``add_message`` calls and the flushes (a chunk's compression, CRC, message indexes, the write).
Checks that both files are the same bytes.

    python benchmarks/mcap_writer.py LOG.mcap [--messages 200000] [--repeat 3] [--flush-every 8] [--json]
"""
from __future__ import annotations

import argparse
import io
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mcap.reader import make_reader  # noqa: E402
from mcap.writer import CompressionType, IndexType, Writer  # noqa: E402

from bench.log.mcap_file import McapFileWriter  # noqa: E402


def _load(path: Path, limit: int):
    schemas, channels, messages = {}, {}, []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = (schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = (channel.topic, channel.message_encoding, channel.schema_id)
            messages.append((channel.id, message.log_time, message.data, message.publish_time, message.sequence))
            if len(messages) >= limit:
                break
    return schemas, channels, messages


def _write(writer, schemas, channels, messages, flush_every: int) -> tuple[float, float]:
    """Writes the file; returns the CPU time of the ``add_message`` calls and of the flushes."""
    writer.start(profile="rsins", library="benchmark")
    for schema_id in sorted(schemas):
        writer.register_schema(*schemas[schema_id])
    for channel_id in sorted(channels):
        writer.register_channel(*channels[channel_id])
    add, flush, clock = writer.add_message, writer.flush, time.process_time
    flush_cpu = 0.0
    cpu0 = clock()
    for k, (channel_id, log_time, data, publish_time, sequence) in enumerate(messages, 1):
        add(channel_id, log_time, data, publish_time, sequence)
        if k % flush_every == 0:
            t0 = clock()
            flush()
            flush_cpu += clock() - t0
    loop_cpu = clock() - cpu0
    writer.finish()
    return loop_cpu - flush_cpu, flush_cpu


def _writers():
    chunk_size = 4 * 1024 * 1024  # RunLogWriter's
    return {"mcap-python": lambda s: Writer(s, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                                            index_types=IndexType.ALL),
            "ours": lambda s: McapFileWriter(s, chunk_size=chunk_size, compression="zstd")}


def _time(make, schemas, channels, messages, flush_every: int):
    stream = io.BytesIO()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    add_cpu, flush_cpu = _write(make(stream), schemas, channels, messages, flush_every)
    return {"cpu": time.process_time() - cpu0, "wall": time.perf_counter() - wall0, "add_message_cpu": add_cpu,
            "flush_cpu": flush_cpu}, stream.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--messages", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--flush-every", type=int, default=8)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    schemas, channels, messages = _load(args.log, args.messages)
    n, payload = len(messages), sum(len(m[2]) for m in messages)
    out = {"log": str(args.log), "messages": n, "payload_bytes": payload, "flush_every": args.flush_every}
    files = {}
    for name, make in _writers().items():
        runs = [_time(make, schemas, channels, messages, max(1, args.flush_every)) for _ in range(args.repeat)]
        files[name] = runs[0][1]
        out[name] = {f"{key}_us_per_message": statistics.median(r[0][key] for r in runs) / n * 1e6
                     for key in runs[0][0]}
    out["same_bytes"] = files["ours"] == files["mcap-python"]
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"{n:,} messages ({payload / n:.0f} B each on average) from {args.log}, a flush every {args.flush_every}; "
          f"us per message, median of {args.repeat}")
    for name in ("mcap-python", "ours"):
        r = out[name]
        print(f"  {name:12s} CPU {r['cpu_us_per_message']:7.2f} (add_message {r['add_message_cpu_us_per_message']:.2f}, "
              f"flushes {r['flush_cpu_us_per_message']:.2f}), wall {r['wall_us_per_message']:.2f}")
    print(f"  same bytes: {out['same_bytes']}")


if __name__ == "__main__":
    main()
