"""`bench replay`: a leg's log through the nav loop again; with nothing changed, the logged solution bit for bit."""
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from bench.log import TOPIC_IMU_BLOCK, TOPIC_NAV_SOLUTION, TOPIC_TABLE_STATUS, RunLogReader
from tiny_campaign import tiny_campaign

ROOT = Path(__file__).resolve().parents[2]

CAMPAIGN = tiny_campaign(legs=((20.0, 5.6, "2m"),), extra="[logging]\nraw_serial = true\n")


def bench(*args, timeout=300):
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=ROOT)


@pytest.fixture(scope="module")
def leg_log(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("leg")
    (tmp / "tiny.toml").write_text(CAMPAIGN)
    proc = bench("run", str(tmp / "tiny.toml"), "-o", str(tmp / "run"))
    assert proc.returncode in (0, 1), proc.stderr  # a 1-min alignment may be "degraded": the log is what counts
    return tmp / "run" / "leg1.mcap"


def solution_columns(path) -> dict:
    return topic_columns(path, TOPIC_NAV_SOLUTION)


def fix_rows(path) -> np.ndarray:
    return np.array([(f.time_s, f.lat_rad, f.lon_rad, f.height_m, *f.vel_enu_mps, f.received_time_s, f.hdop,
                      f.valid) for f in RunLogReader(path).gps_fixes()], dtype=float)


def topic_columns(path, topic) -> dict:
    out = {}
    for c in RunLogReader(path).columns([topic]):
        for k, v in c.columns.items():
            if isinstance(v, np.ndarray):
                out.setdefault(k, []).append(v)
    return {k: np.concatenate(v) for k, v in out.items()}


def test_replay_unchanged_is_bit_identical(leg_log, tmp_path):
    out = tmp_path / "OUT.mcap"  # the acceptance form: -o OUT.mcap --json
    proc = bench("replay", str(leg_log), "-o", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    logged, replayed = solution_columns(leg_log), solution_columns(out)
    assert len(logged["time_s"]) > 1000
    assert logged.keys() == replayed.keys()
    for name in logged:
        assert np.array_equal(logged[name], replayed[name], equal_nan=True), name
    summary = json.loads(proc.stdout)
    assert summary == json.loads((tmp_path / "OUT.summary.json").read_text())
    leg = json.loads((leg_log.parent / "summary.json").read_text())["legs"][0]
    assert summary["max_position_error_m"] == leg["max_position_error_m"]  # to the last digit
    assert summary["max_position_error_nmi"] == pytest.approx(leg["max_position_error_nmi"], rel=1e-12)
    assert summary["navigated_s"] == pytest.approx(leg["navigated_s"], abs=1e-6)
    assert summary["final_position_error_nmi"] == pytest.approx(leg["final_position_error_nmi"], rel=1e-12)
    assert summary["settings"]["align_s"] == 60.0
    assert summary["source_log"] == str(leg_log)
    meta = RunLogReader(out).metadata()["rsins.run"]
    assert json.loads(meta["replay_settings"])["align_method"] == "zero-velocity"
    # the replayed log carries what it navigated on (table statuses, GPS fixes) and what made it
    src, rep = topic_columns(leg_log, TOPIC_TABLE_STATUS), topic_columns(out, TOPIC_TABLE_STATUS)
    assert len(src["time_s"]) > 1000
    for name in ("time_s", "angle_rad", "rate_rad_s", "mode", "in_position", "faults", "ack_counter"):
        assert np.array_equal(src[name], rep[name]), name
    src, rep = fix_rows(leg_log), fix_rows(out)
    assert len(src) > 100 and np.array_equal(src, rep)
    replay_meta = RunLogReader(out).metadata()["rsins.replay"]
    source_meta = RunLogReader(leg_log).metadata()["rsins.run"]
    assert replay_meta["source_log"] == str(leg_log.resolve()) and replay_meta["source_leg"] == "1"
    assert replay_meta["source_seed"] == source_meta["seed"] and replay_meta["input"] == "decoded"
    assert replay_meta["label"] == "replay of leg1.mcap (nothing changed)" and replay_meta["changed"] == ""
    assert meta["replay"] == "true" and meta["rate_dps"] == source_meta["rate_dps"]
    events = [e for e in RunLogReader(out).events() if e.name == "replay"]
    assert events and events[0].data["align_s"] == 60.0
    print(f"\nreplay: {summary['samples']} samples, {summary['samples_per_s']:,.0f} samples/s "
          f"(wall {summary['wall_s']} s, read {summary['read_s']} s; nav alone "
          f"{summary['nav_samples_per_s']:,.0f} samples/s)")


def test_replay_with_other_alignment_and_an_export_for_other_tools(leg_log, tmp_path):
    out = tmp_path / "out"
    proc = bench("replay", str(leg_log), "--alignment-duration", "30", "-o", str(out),
                 "--export-imu", str(tmp_path / "imu.npz"))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["align_s"] == 30.0
    assert summary["navigated_s"] == pytest.approx(120.0, abs=0.1)  # the leg's duration, from 30 s on
    replayed = solution_columns(out / "replay.mcap")
    assert replayed["time_s"][0] < solution_columns(leg_log)["time_s"][0]
    assert RunLogReader(out / "replay.mcap").metadata()["rsins.replay"]["changed"] == "alignment_duration"
    # the export: the logged increments as they were (errors in, no truth), the replay's solution, the fixes
    data = np.load(tmp_path / "imu.npz")
    samples, nav, gps = data["samples"], data["nav"], data["gps"]
    imu = topic_columns(leg_log, TOPIC_IMU_BLOCK)
    assert np.array_equal(samples[:, 0], imu["device_time_s"])
    for col, name in enumerate(("dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_mps", "dv_y_mps", "dv_z_mps")):
        assert np.array_equal(samples[:, 8 + col], imu[name]), name
    assert np.isnan(samples[:, 2:8]).all() and "true_* = NaN" in str(data["header"])
    table = topic_columns(leg_log, TOPIC_TABLE_STATUS)
    # at a sample that falls on a status time, the column is that status's angle (mod 2π: unwrapped)
    at = np.minimum(np.searchsorted(samples[:, 0], table["time_s"]), len(samples) - 1)
    on = np.abs(samples[at, 0] - table["time_s"]) < 1e-9
    assert on.sum() > 1000
    step = np.remainder(samples[at[on], 1] - table["angle_rad"][on] + math.pi, 2 * math.pi) - math.pi
    assert np.abs(step).max() < 1e-6
    for col, name in enumerate(("time_s", "lat_rad", "lon_rad")):
        assert np.array_equal(nav[:, col], replayed[name]), name
    assert np.array_equal(nav[:, 10], replayed["position_error_north_m"], equal_nan=True)
    fixes = fix_rows(leg_log)
    assert np.array_equal(gps[:, 2], fixes[:, 1]) and np.array_equal(gps[:, 1], fixes[:, 7])
    proc = bench("replay", str(leg_log), "-o", str(tmp_path / "o2"), "--export-imu", str(tmp_path / "imu.mat"))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "--export-imu" in proc.stderr


@pytest.mark.parametrize("case", ["missing", "not_mcap", "calibration", "output"])
def test_bad_input_is_one_line_exit_2(leg_log, tmp_path, case):
    log, out, extra = str(leg_log), tmp_path / "out", []
    if case == "missing":
        log = str(tmp_path / "nope.mcap")
    elif case == "not_mcap":
        (tmp_path / "x.mcap").write_text("hello")
        log = str(tmp_path / "x.mcap")
    elif case == "calibration":
        extra = ["--calibration", str(tmp_path / "nope.toml")]
    else:
        out.mkdir()
        (out / "keep").write_text("x")
    proc = bench("replay", log, *extra, "-o", str(out))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "error" in proc.stderr


def test_replay_with_a_calibration(leg_log, tmp_path):
    cal = tmp_path / "cal.toml"
    cal.write_text(textwrap.dedent("""
        [gyro]
        bias_dph = [0.05, -0.04, 0.03]
        [accel]
        bias_ug = [200, -150, 100]
    """))
    out = tmp_path / "out"
    proc = bench("replay", str(leg_log), "--calibration", str(cal), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["calibration"] is not None
    logged, replayed = solution_columns(leg_log), solution_columns(out / "replay.mcap")
    assert len(logged["lat_rad"]) == len(replayed["lat_rad"])
    assert not np.array_equal(logged["lat_rad"], replayed["lat_rad"])  # the compensation reached the navigation


def test_the_publish_time_order_of_gps_fixes_gives_the_same_solution(leg_log):
    """The rule a hardware log needs (the GPS driver's clock is the host's): the log's write order."""
    from bench.review import replay

    reader = RunLogReader(leg_log)
    cfg, _ = replay.leg_config(reader)
    streams = replay.read_streams(reader)
    got = {}
    for rule in ("arrival", "publish"):
        sols = []
        replay.replay(streams, cfg, on_solutions=sols.extend, gps_order=rule)
        got[rule] = np.array([[s.lat_rad, s.lon_rad, s.position_error_north_m, s.position_error_east_m]
                              for s in sols])
    assert np.array_equal(got["arrival"], got["publish"], equal_nan=True)
    logged = solution_columns(leg_log)
    assert np.array_equal(got["publish"][:, 0], logged["lat_rad"])


FAULTS = "imu.ber=1e-6,imu.stalls=[[90,0.5]],gps.outages=[[100,20]],turntable.rx_drop_probability=0.05"


def test_replay_of_a_faulted_leg_is_bit_identical(tmp_path):
    """IMU bit errors (split reads) and a stall, a GPS outage, dropped table statuses. The table rule
    needs its one-sample lead here: with statuses only up to each block's last sample, 150 solutions in
    the outage's window differed by ~2e-15 rad in table angle and heading (extrapolated, not
    interpolated, at a constant rate)."""
    (tmp_path / "tiny.toml").write_text(CAMPAIGN)
    proc = bench("run", str(tmp_path / "tiny.toml"), "-o", str(tmp_path / "run"), "--faults", FAULTS)
    assert proc.returncode in (0, 1), proc.stderr
    log = tmp_path / "run" / "leg1.mcap"
    out = tmp_path / "out"
    proc = bench("replay", str(log), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    logged, replayed = solution_columns(log), solution_columns(out / "replay.mcap")
    assert logged.keys() == replayed.keys()
    for name in logged:
        assert np.array_equal(logged[name], replayed[name], equal_nan=True), name
    assert json.loads((out / "summary.json").read_text())["nav_events"]["imu_gap"] >= 1


def test_replay_from_the_raw_bytes_is_the_replay_from_the_decoded_channels_bit_for_bit(leg_log, tmp_path):
    """The leg logged its serial bytes and CAN frames: re-decoded through the drivers' own decoders
    (fog_imu, gps_nmea, turntable_920e), they give the logged blocks, fixes and statuses, and the
    replayed solution is the logged one."""
    from bench.review import replay

    reader = RunLogReader(leg_log)
    decoded, raw = replay.read_streams(reader), replay.read_raw_streams(reader)
    for name in decoded.samples.dtype.names:
        assert np.array_equal(decoded.samples[name], raw.samples[name]), name
    assert np.array_equal(decoded.bounds, raw.bounds)
    n = decoded.statuses.shape[1]
    # the raw CAN may hold a few statuses more at the end (received after the last delivery to the log)
    assert n > 1000 and 0 <= raw.statuses.shape[1] - n <= 5
    assert np.array_equal(decoded.statuses, raw.statuses[:, :n])
    for name in ("mode", "in_position", "faults", "ack_counter"):
        assert np.array_equal(decoded.table_state[name], raw.table_state[name][:n]), name
    key = lambda f: (f.time_s, f.lat_rad, f.lon_rad, f.height_m, f.vel_enu_mps, f.received_time_s, f.valid)  # noqa: E731
    assert len(decoded.fixes) > 100 and [key(f) for f in decoded.fixes] == [key(f) for f in raw.fixes]
    from bench.cli import main as bench_main

    out = tmp_path / "out"
    assert bench_main(["replay", str(leg_log), "--from-raw", "-o", str(out)]) == 0  # in-process: no start-up
    logged, replayed = solution_columns(leg_log), solution_columns(out / "replay.mcap")
    assert logged.keys() == replayed.keys()
    for name in logged:
        assert np.array_equal(logged[name], replayed[name], equal_nan=True), name
    assert RunLogReader(out / "replay.mcap").metadata()["rsins.replay"]["input"] == "raw"


# ------------------------------------------------------------------ streaming (issue 16's last goals)
@pytest.fixture(scope="module")
def replayed(leg_log, tmp_path_factory):
    """The leg replayed in process (no start-up), nothing changed: OUT/replay.mcap."""
    from bench.cli import main as bench_main

    out = tmp_path_factory.mktemp("replayed") / "out"
    assert bench_main(["replay", str(leg_log), "-o", str(out)]) == 0
    return out / "replay.mcap"


def test_the_feeder_in_any_pieces_gives_the_whole_replay(leg_log):
    """The streaming rule (blocks wait for the statuses past their end and for the next block's key) fed
    in random pieces, statuses and blocks interleaved as a file might hold them, against the whole-leg
    feed: the same solution bit for bit and the same events. With the watermark off by one status or one
    block (a block sent before its statuses, a fix after the wrong block) the table angle or the GPS
    reference of some solutions would differ."""
    from bench.review import replay

    reader = RunLogReader(leg_log)
    cfg, _ = replay.leg_config(reader)
    streams = replay.read_streams(reader)
    whole = []
    nav = replay.replay(streams, cfg, on_columns=whole.append)
    expected = {k: np.concatenate([c[k] for c in whole]) for k in whole[0]}
    events = [(e.time_s, e.kind) for e in nav.events]
    rng = np.random.default_rng(16)
    samples, bounds, statuses, fixes, (imu_pub, gps_pub) = streams[:5]
    for trial, rule in enumerate(("arrival", "arrival", "publish")):  # publish: a hardware log's rule
        publish = rule == "publish"
        got = []
        nav = replay.new_nav(cfg, on_columns=got.append)
        feeder = replay.Feeder(nav, cfg, replay.fix_keys(fixes, gps_pub if publish else None),
                               lambda idx: [fixes[i] for i in idx], publish)
        b = s = 0
        n_blocks, n_status = len(bounds) - 1, statuses.shape[1]
        while b < n_blocks or s < n_status:
            if s < n_status and (b >= n_blocks or rng.random() < 0.5):  # a few statuses
                step = int(rng.integers(1, 400))
                feeder.add_statuses(statuses[:, s:s + step])
                s += step
            else:  # a few blocks, as one batch of the file
                step = int(rng.integers(1, 40))
                rows = np.diff(bounds[b:b + step + 1])
                feeder.add_blocks(samples[bounds[b]:bounds[min(b + step, n_blocks)]], rows,
                                  imu_pub[b:b + step] if publish else None)
                b += step
            feeder.pump()
        feeder.pump(final=True)
        assert feeder.n_blocks == n_blocks and feeder.samples == len(samples)
        result = {k: np.concatenate([c[k] for c in got]) for k in got[0]}
        for name in expected:
            assert np.array_equal(expected[name], result[name], equal_nan=True), (trial, name)
        assert [(e.time_s, e.kind) for e in nav.events] == events


def test_nav_batches_are_protobufs_bytes_cut_as_the_writer_cuts(tmp_path):
    """bench/log/copy.py against the references it replaces: protobuf's serializer (NavSolutionBatch) and
    RunLogWriter's own batching (1 s of log time, at most max_batch_rows rows)."""
    from bench.log import RunLogWriter
    from bench.log import proto
    from bench.log.copy import NAV_BATCH_COLUMNS, encode_nav_batches, nav_batch_cuts

    rng = np.random.default_rng(3)
    n = 3000
    # 10 Hz, with bursts (more than max_batch_rows in a second) and gaps
    t = 7.0 + np.cumsum(np.tile(np.r_[np.full(100, 0.1), np.full(60, 0.01), [2.5]], n // 161 + 1)[:n])
    cols = {k: rng.normal(size=n) for k in NAV_BATCH_COLUMNS}
    cols["time_s"] = t
    cols["status"] = rng.choice([0, 2, 34, 127, 128, 300, 70000, 2 ** 32 - 1], n)  # 1- to 5-byte varints
    cols["ship_heading_error_rad"][::3] = np.nan
    cols["position_error_north_m"][::7] = -0.0
    path = tmp_path / "w.mcap"
    with RunLogWriter(path, raw_serial=False, raw_can=False, max_batch_rows=25) as log:
        log.write_nav_solution_columns(**{k: v for k, v in cols.items() if k != "position_error_horizontal_m"})
    cols["position_error_horizontal_m"] = np.hypot(cols["position_error_north_m"], cols["position_error_east_m"])
    written = [len(c.columns["time_s"]) for c in RunLogReader(path).columns([TOPIC_NAV_SOLUTION])]
    starts, ends = nav_batch_cuts(t, 1.0, 25, final=True)
    assert (ends - starts).tolist() == written and max(written) == 25
    open_starts, _ = nav_batch_cuts(t, 1.0, 25, final=False)  # the last batch not full: held back
    assert len(open_starts) == len(starts) - 1
    for b, data in enumerate(encode_nav_batches(cols, starts, ends)):
        part = {k: np.asarray(v)[starts[b]:ends[b]].tolist() for k, v in cols.items()}
        assert data == proto.NavSolutionBatch(**part).SerializeToString(), b


def _encoded(path, topics):
    out = {t: [] for t in topics}
    for batches in RunLogReader(path).read_chunks(topics, fields={t: () for t in topics}, encoded=topics):
        for b in batches:
            out[b.topic] += list(zip(b.log_time_ns.tolist(), b.publish_time_ns.tolist(), b.messages))
    return out


def test_the_inputs_are_copied_verbatim_and_the_fixes_interleaved_as_logged(leg_log, replayed):
    """Table statuses, table states and GPS fixes: the same bytes, log and publish times as the leg's. And
    each fix sits in file order before the nav batches written after its delivery, as live: ``bench view``
    holds a fix's velocity for the nav rows after it in file order (bench/review/gps_reference.py)."""
    from bench.log import TOPIC_GPS_FIX, TOPIC_TABLE_STATE
    from bench.review.gps_reference import gps_velocity_fixes, held_gps_velocity

    topics = [TOPIC_TABLE_STATUS, TOPIC_TABLE_STATE, TOPIC_GPS_FIX]
    src, rep = _encoded(leg_log, topics), _encoded(replayed, topics)
    assert len(src[TOPIC_TABLE_STATUS]) > 100 and len(src[TOPIC_GPS_FIX]) > 100 and src[TOPIC_TABLE_STATE]
    for topic in topics:
        assert rep[topic] == src[topic], topic
    held = {}
    for name, path in (("leg", leg_log), ("replay", replayed)):
        east = []
        last = np.full(2, np.nan)
        for batches in RunLogReader(path).read_chunks([TOPIC_NAV_SOLUTION, TOPIC_GPS_FIX]):
            order, velocity, _ = gps_velocity_fixes(b for b in batches if b.topic == TOPIC_GPS_FIX)
            for b in batches:
                if b.topic == TOPIC_NAV_SOLUTION:
                    east.append(held_gps_velocity(b, order, velocity, last)[0])
            if len(order):
                last = velocity[-1]
        held[name] = np.concatenate(east)
    assert len(held["leg"]) == len(held["replay"]) > 1000
    # the same fix held for nearly every row (the live writer also cut a batch at each wall-clock flush)
    assert np.mean(held["leg"] == held["replay"]) > 0.95


def _file_order(path, topics):
    """(topic, log time, payload) of ``topics``' messages in file order."""
    records = []
    for batches in RunLogReader(path).read_chunks(topics, fields={t: () for t in topics}, encoded=topics):
        for b in batches:
            records += zip(np.asarray(b.order).tolist(), [b.topic] * len(b.messages), b.log_time_ns.tolist(),
                           b.messages)
    return [r[1:] for r in sorted(records, key=lambda r: r[0])]


def test_the_nav_call_on_many_blocks_writes_the_log_the_per_block_calls_write(leg_log, tmp_path, monkeypatch):
    """The feeder's one ``NavLoop.on_imu_blocks`` call per pump against its definition (on_table_columns,
    on_imu, on_gps block by block, each group of fixes marked for the sink as it is delivered): the same
    replayed log, message for message in file order (the nav batches, the fixes interleaved between them;
    the events), with the solution sink flushing every 100 rows so that the marks span many flushes."""
    from bench.cli import main as bench_main
    from bench.log import TOPIC_EVENTS, TOPIC_GPS_FIX, TOPIC_TABLE_STATE
    from bench.review import replay
    from drivers.interfaces import ImuBlock

    def per_block(self, samples, starts, ends, uptos, stops):  # the feeder's delivery before on_imu_blocks
        for first, last, upto, stop in zip(starts.tolist(), ends.tolist(), uptos, stops):
            if upto > self.sent:
                self.nav.on_table_columns(self.statuses[:, self.sent - self.base:upto - self.base])
                self.sent = upto
            self.nav.on_imu(ImuBlock(samples[first:last]))
            if stop is not None and stop > self.next_fix:
                self._deliver(stop)  # the fixes, marked at the solutions made so far
        if self.on_delivered is not None:
            self.on_delivered()

    monkeypatch.setattr(replay.SolutionSink.__init__, "__defaults__", (False, 100))
    topics = [TOPIC_NAV_SOLUTION, TOPIC_GPS_FIX, TOPIC_TABLE_STATE, TOPIC_TABLE_STATUS, TOPIC_EVENTS]
    logs, summaries = {}, {}
    for name in ("many", "per_block"):
        if name == "per_block":
            monkeypatch.setattr(replay.Feeder, "_deliver_blocks", per_block)
        out = tmp_path / name
        assert bench_main(["replay", str(leg_log), "-o", str(out)]) == 0
        logs[name] = _file_order(out / "replay.mcap", topics)
        summaries[name] = {k: v for k, v in json.loads((out / "summary.json").read_text()).items()
                           if not k.endswith(("_s", "_per_s")) and k != "output"}
    nav_batches = [r for r in logs["many"] if r[0] == TOPIC_NAV_SOLUTION]
    assert len(nav_batches) > 50  # 1 s batches, flushed 100 rows at a time
    # the events in their own order (the writer files them as its flusher thread runs), the rest as written
    for name, log in logs.items():
        logs[name] = ([r for r in log if r[0] != TOPIC_EVENTS], [r for r in log if r[0] == TOPIC_EVENTS])
    assert logs["many"] == logs["per_block"]
    assert summaries["many"] == summaries["per_block"]


def _rechunked(source, path, chunk_size):
    """``source``'s metadata, attachments and messages in a log of chunks of ``chunk_size`` bytes."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(source, "rb") as f_in, open(path, "wb") as f_out:
        reader, writer = make_reader(f_in), Writer(f_out, chunk_size=chunk_size)
        header = reader.get_header()
        writer.start(header.profile, header.library)
        # the self-description first, where the leg wrote it (a cut log keeps it)
        for metadata in reader.iter_metadata():
            writer.add_metadata(metadata.name, metadata.metadata)
        for attachment in reader.iter_attachments():
            writer.add_attachment(attachment.create_time, attachment.log_time, attachment.name,
                                  attachment.media_type, attachment.data)
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas.get(channel.schema_id, 0), channel.metadata)
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
        writer.finish()
    return path


def test_a_truncated_log_is_replayed_as_far_as_it_reads_with_a_one_line_warning(leg_log, tmp_path, capsys):
    """A crashed run's log (no summary, cut mid-chunk): the readable part, said in one line; a log cut
    before its campaign is one line of error (exit 2). In process: a traceback would fail the test."""
    from bench.cli import main as bench_main

    # the leg writes a chunk per wall-clock flush, and a fast leg makes few: the same messages in
    # small chunks, so that a cut at 60 % of the bytes leaves whole chunks of IMU blocks before it
    data = _rechunked(leg_log, tmp_path / "small-chunks.mcap", chunk_size=64 * 1024).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(len(data) * 0.6)])
    capsys.readouterr()
    assert bench_main(["replay", str(cut), "-o", str(tmp_path / "out"), "--json"]) == 0
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "warning" in lines[0] and "truncated" in lines[0], captured.err
    summary = json.loads(captured.out)
    full = len(topic_columns(leg_log, TOPIC_IMU_BLOCK)["device_time_s"])
    assert summary["source_truncated"] and 0 < summary["samples"] < full
    head = tmp_path / "head.mcap"
    head.write_bytes(data[:200])
    assert bench_main(["replay", str(head), "-o", str(tmp_path / "out2")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_view_shows_an_original_with_two_of_its_replays_in_one_column(leg_log, replayed, tmp_path):
    """`bench view ORIG REPLAY1 REPLAY2`: both replays in the original's plots, each line named by its
    label, one difference plot each (nothing changed: exactly 0; another alignment: not)."""
    from bench.cli import main as bench_main
    from bench.review import view

    changed = tmp_path / "changed"
    assert bench_main(["replay", str(leg_log), "-o", str(changed), "--alignment-duration", "30"]) == 0
    lines = []
    legs, stats = view.build_recording([leg_log, replayed, changed / "replay.mcap"], tmp_path / "three.rrd",
                                       max_points=200_000, out=lines.append)
    assert [leg.label for leg in legs] == ["leg1", "leg1-replay", "leg1-replay_2"]
    assert [leg.role for leg in legs] == ["original", "replay", "replay"]
    assert legs[0].partners == ["leg1-replay", "leg1-replay_2"]
    assert [leg.series_name for leg in legs] == [None, "leg1-replay", "leg1-replay_2"]
    assert legs[1].difference_range_m == (0.0, 0.0)
    low, high = legs[2].difference_range_m
    assert max(abs(low), abs(high)) > 0
    (column,) = view.plot_columns(legs)
    contents = {title: entities for title, _, entities in column["plots"]}
    position = [e for title, e in contents.items() if "horizontal position error (m)" in title]
    assert position == [["/leg1/position_error_m/**", "/leg1-replay/position_error_m/**",
                         "/leg1-replay_2/position_error_m/**"]]
    differences = [e for title, e in contents.items() if "original −" in title]
    assert differences == [["/leg1-replay/position_error_difference_m/**"],
                           ["/leg1-replay_2/position_error_difference_m/**"]]
    for entity in ("/leg1-replay/position_error_difference_m/original_minus_replay",
                   "/leg1-replay_2/position_error_difference_m/original_minus_replay"):
        assert stats.points_by_entity.get(entity, 0) > 0, entity
    assert sum("a replay of" in line for line in lines) == 2


# ------------------------------------------------------------------ benchmarks/replay.py --breakdown
def _replay_benchmark():
    import importlib.util
    spec = importlib.util.spec_from_file_location("replay_benchmark", ROOT / "benchmarks" / "replay.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_part_clock_counts_each_part_exclusive_of_the_parts_it_calls_and_restores_the_methods():
    import time

    def burn(seconds):
        t0 = time.thread_time()
        while time.thread_time() - t0 < seconds:
            pass

    class Work:
        def outer(self):
            burn(0.02)
            self.inner()

        def inner(self):
            burn(0.06)

        @staticmethod
        def alone():
            burn(0.01)

    originals = (Work.__dict__["outer"], Work.__dict__["inner"], Work.__dict__["alone"])
    bench_mod = _replay_benchmark()
    with bench_mod.part_clock(((Work, "outer", "outer"), (Work, "inner", "inner"), (Work, "alone", "alone"))) as t:
        Work().outer()
        Work.alone()
    assert (Work.__dict__["outer"], Work.__dict__["inner"], Work.__dict__["alone"]) == originals
    # outer burns 0.02 s itself and 0.06 s in inner: its own figure must not hold inner's
    assert 0.06 <= t["inner"] < 0.075
    assert 0.02 <= t["outer"] < 0.035
    assert 0.01 <= t["alone"] < 0.025


def test_breakdown_accounts_for_the_main_thread_and_names_the_reading_navigating_and_writing(leg_log):
    b = _replay_benchmark().breakdown(leg_log)
    parts = b["parts_cpu_s"]
    main_parts = sum(v for k, v in parts.items() if "(main" in k or k == "main, other")
    assert main_parts == pytest.approx(b["main_thread_cpu_s"], abs=0.01)  # every main-thread second placed once
    for label in ("read: decompress, CRC, walk (2 unpack threads)", "navigate: feeder + nav loop (main)",
                  "write: messages into mcap (main; chunks compressed when full)"):
        assert parts[label] > 0, label
    assert b["cpu_s"] >= b["main_thread_cpu_s"]
