"""FOG IMU decoding throughput and a real-time no-loss soak.

    python benchmarks/imu_decode.py                 # short run (about 10 s)
    python benchmarks/imu_decode.py --json          # machine-readable summary
    python benchmarks/imu_decode.py --soak-minutes 10 --rate 1000

Measures
  1. frames/s decoding a byte buffer with FrameDecoder (goal >= 500,000/s),
     whole buffer at once and in 64 kB chunks as a serial reader sees it;
  2. pty -> FogImu sustained frames/s: a writer thread pushes frames into a
     pty as fast as the pty takes them, the driver reads the slave path
     (goal >= 50,000/s, and no frame lost);
  3. a real-time soak: the emulator at --rate Hz on a pty, the driver reading,
     for --soak-minutes; passes when every frame sent arrives (no gap, no CRC error).
Exit status 1 when a goal is missed.
"""
from __future__ import annotations

import argparse
import json
import os
import select
import sys
import tempfile
import threading
import time

import numpy as np

from drivers.fog_imu.codec import FrameDecoder, encode_frames
from drivers.fog_imu.driver import FogImu
from sim_backends.fog_imu_emulator import FogImuEmulator, earth_rate_gravity_source
from sim_backends.pty_link import open_pty

DECODE_GOAL_FPS = 500_000
PTY_GOAL_FPS = 50_000


def synthetic_frames(n: int, seed: int = 0, rate_hz: float = 1000.0) -> bytes:
    rng = np.random.default_rng(seed)
    dtheta = rng.normal(0.0, 1e-5, (n, 3))
    dv = rng.normal(0.0, 1e-2, (n, 3))
    time_us = np.rint(np.arange(1, n + 1) * (1e6 / rate_hz)).astype(np.int64)
    return encode_frames(dtheta, dv, np.arange(n), time_us)


def bench_buffer_decode(n_frames: int, repeats: int = 3) -> dict:
    data = synthetic_frames(n_frames)
    best_whole = best_chunked = 0.0
    for _ in range(repeats):
        decoder = FrameDecoder()
        t0 = time.perf_counter()
        block = decoder.feed(data)
        best_whole = max(best_whole, len(block) / (time.perf_counter() - t0))
        assert len(block) == n_frames and decoder.counters.crc_errors == 0

        decoder = FrameDecoder()
        chunk = 65536
        t0 = time.perf_counter()
        got = 0
        for i in range(0, len(data), chunk):
            got += len(decoder.feed(data[i : i + chunk]))
        best_chunked = max(best_chunked, got / (time.perf_counter() - t0))
        assert got == n_frames and decoder.counters.missing_frames == 0
    return {
        "frames": n_frames,
        "whole_buffer_frames_per_s": round(best_whole),
        "chunked_64k_frames_per_s": round(best_chunked),
        "goal_frames_per_s": DECODE_GOAL_FPS,
        "pass": min(best_whole, best_chunked) >= DECODE_GOAL_FPS,
    }


def bench_pty_driver(duration_s: float) -> dict:
    """Writer thread floods a pty; the driver drains it. Frames/s actually decoded."""
    link = open_pty()
    block_frames = 4096
    # Pre-encode one block with rolling sequence/time; re-encode times per block is
    # not needed for throughput, but sequence must stay continuous: 4096 % 128 == 0.
    payload = synthetic_frames(block_frames)
    stop = threading.Event()
    sent = {"bytes": 0}

    def writer() -> None:
        view = memoryview(payload)
        offset = 0
        while not stop.is_set():
            _, writable, _ = select.select([], [link.master_fd], [], 0.05)
            if not writable:
                continue
            try:
                n = os.write(link.master_fd, view[offset : offset + 65536])
            except BlockingIOError:
                continue
            offset += n
            if offset >= len(view):
                offset = 0
            sent["bytes"] = sent.get("bytes", 0) + n

    driver = FogImu(link.slave_path, read_timeout_s=0.002)
    driver.open()
    thread = threading.Thread(target=writer, daemon=True)
    thread.start()
    got = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < duration_s:
        got += len(driver.read_block())
    elapsed = time.perf_counter() - t0
    stop.set()
    thread.join(2.0)
    driver.close()
    link.close()
    c = driver.counters
    fps = got / elapsed
    return {
        "duration_s": round(elapsed, 3),
        "frames": got,
        "frames_per_s": round(fps),
        "bytes_sent": sent.get("bytes", 0),
        "missing_frames": c.missing_frames,
        "crc_errors": c.crc_errors,
        "discarded_bytes": c.discarded_bytes,
        "goal_frames_per_s": PTY_GOAL_FPS,
        "pass": fps >= PTY_GOAL_FPS and c.missing_frames == 0 and c.crc_errors == 0,
    }


def soak(minutes: float, rate_hz: float, progress: bool = True) -> dict:
    """Emulator in real time on a pty, driver reading; every frame sent must arrive."""
    duration_s = minutes * 60.0
    with tempfile.TemporaryDirectory() as tmp:
        link_path = os.path.join(tmp, "imu")
        link = open_pty(link_path)
        emulator = FogImuEmulator(earth_rate_gravity_source(rate_hz), link, rate_hz=rate_hz)
        driver = FogImu(link_path, rate_hz=rate_hz, read_timeout_s=0.005)
        driver.open()
        stop = threading.Event()
        thread = threading.Thread(
            target=emulator.run_realtime, args=(stop,), kwargs={"duration_s": duration_s}, daemon=True
        )
        t0 = time.monotonic()
        thread.start()
        got = 0
        last_time_s = None
        max_step_s = 0.0
        next_report = t0 + 10.0
        while thread.is_alive() or time.monotonic() - t0 < duration_s + 0.5:
            block = driver.read_block()
            if len(block):
                got += len(block)
                times = block.device_time_s
                if last_time_s is not None:
                    times = np.concatenate([[last_time_s], times])
                if times.size > 1:
                    max_step_s = max(max_step_s, float(np.diff(times).max()))
                last_time_s = float(block.device_time_s[-1])
            now = time.monotonic()
            if progress and now >= next_report:
                print(
                    f"soak {now - t0:7.1f}/{duration_s:.0f} s  frames {got}  "
                    f"missing {driver.counters.missing_frames}",
                    file=sys.stderr,
                    flush=True,
                )
                next_report += 10.0
            if not thread.is_alive() and got >= emulator.stats.frames_sent:
                break
        stop.set()
        thread.join(2.0)
        # Drain what is still in flight.
        for _ in range(50):
            got += len(driver.read_block())
            if got >= emulator.stats.frames_sent:
                break
        driver.close()
        link.close()
    c = driver.counters
    sent = emulator.stats.frames_sent
    return {
        "minutes": minutes,
        "rate_hz": rate_hz,
        "frames_sent": sent,
        "frames_received": got,
        "missing_frames": c.missing_frames,
        "sequence_gaps": c.sequence_gaps,
        "crc_errors": c.crc_errors,
        "discarded_bytes": c.discarded_bytes,
        "emulator_bytes_overflowed": emulator.stats.bytes_overflowed,
        "max_device_time_step_s": round(max_step_s, 6),
        "pass": got == sent and c.missing_frames == 0 and c.crc_errors == 0 and c.discarded_bytes == 0,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000, help="frames in the decode buffer")
    parser.add_argument("--pty-seconds", type=float, default=3.0, help="pty flood duration")
    parser.add_argument("--soak-minutes", type=float, default=0.05, help="real-time soak length (0 = skip)")
    parser.add_argument("--rate", type=float, default=1000.0, help="soak IMU rate, Hz (100-1000)")
    parser.add_argument("--json", action="store_true", help="print one JSON summary")
    args = parser.parse_args(argv)

    results = {"buffer_decode": bench_buffer_decode(args.frames)}
    if not args.json:
        print(json.dumps({"buffer_decode": results["buffer_decode"]}), flush=True)
    results["pty_driver"] = bench_pty_driver(args.pty_seconds)
    if not args.json:
        print(json.dumps({"pty_driver": results["pty_driver"]}), flush=True)
    if args.soak_minutes > 0:
        results["soak"] = soak(args.soak_minutes, args.rate, progress=not args.json)
        if not args.json:
            print(json.dumps({"soak": results["soak"]}), flush=True)
    results["pass"] = all(r["pass"] for r in results.values() if isinstance(r, dict))
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(f"IMU decode benchmarks: {'PASS' if results['pass'] else 'FAIL'}")
    return 0 if results["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
