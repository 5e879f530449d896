"""`bench replay LOG.mcap -o OUT`: the nav loop run again on what a leg logged (issue #16).

The decoded IMU blocks, table statuses and GPS fixes of the log are fed to a new ``NavLoop``
in the order the live bench delivered them (``DeviceBench._deliver_*``: per sensor drain,
table statuses, then the IMU blocks, then the GPS fixes), so with nothing changed the
replayed solution is the logged one, bit for bit. The ordering rule, from the log's time line:

* before an IMU block, every table status up to one IMU sample period past its last sample (a drain
  at ``now`` has the statuses up to ``now``, the IMU samples up to one period behind it; one batch:
  the nav loop unwraps the table angle per batch, so the batches must be the live ones);
* a GPS fix's ``received_time_s`` is the driver clock at the drain that read it (the lockstep
  world's time): it is delivered after the last IMU block whose last sample is at or before it.

Streaming (the decoded channels, no ``--export-imu``): the log is read in bounded chunks, by its chunk
index, in three passes: the GPS fixes' numbers (review chunks only: 16 floats a fix, the GpsFix objects
made as delivered), then the IMU blocks and table statuses a chunk group (~1 MB compressed) at a time,
with the review chunks read a third time in step for the fixes and /table/state to copy. ``Feeder``
applies the rule above as they come: a block waits until a status later than its end plus one sample
period has been read (the statuses are in delivery order and their running maximum only rises) and until
the next block's key is known (the fixes after a block are those keyed below the next block). Nothing
else waits, so memory is flat in the leg's length: what waits is bounded by how far the file order runs
behind the time line (the writer's 1 s batches and its flushes) or by a table silence. The alignment is
the nav loop's own streaming (``NavLoop`` feeds its aligner block by block): nothing to hold for it.
``--from-raw`` and ``--export-imu`` hold the leg's streams whole (``read_streams``/``read_raw_streams``,
the same ``Feeder`` fed at once; the export's file is sized up front).

Input: the decoded channels (IMU blocks, table statuses, GPS fixes) by default. ``--from-raw`` re-decodes
the bytes instead, through the drivers' own decoders: the IMU's logged serial chunks through
``drivers.fog_imu`` ``FrameDecoder`` (one block per chunk, as ``FogImu.read_block`` made them), the GPS's
through ``NmeaGps.feed`` at each chunk's logged time, the received CAN frames through ``Turntable920E``
(the DBC codec, its time unwrapping, on the frames' logged times). It needs ``[logging] raw_serial = true``
(raw CAN is always logged; without it the decoded statuses are used). A log with raw bytes but no decoded
IMU blocks is replayed from raw without the flag. On a virtual leg both give the logged solution bit for
bit (tested); limits: an NMEA epoch the live driver closed by its timeout (an outage mid-epoch) closes
at the next sentence instead, and on a hardware log the statuses lack the live shift of the table's
clock to the IMU's (``HardwareBench.service``), so use the decoded channels there. The raw CAN may
hold a few statuses more at the end than the decoded channel (received after the last delivery to the
log): they come after the last IMU block and change nothing. Slower: 0.55 s of CPU to re-decode a
3-minute leg against 0.03 s to read its decoded channels (each CAN frame as a python-can Message through
the driver's general path; ~0.07 M samples/s).

OUT is a directory (new or empty): ``replay.mcap`` and ``summary.json`` (as ``--json`` prints); or a
new ``OUT.mcap``, the log itself, with ``OUT.summary.json`` beside it. ``--export-imu FILE``
also writes the logged increments, table angle, the replay's nav solution and the GPS fixes in the
format of ``bench simulate --export-imu`` (bench/log/imu_export.py; no truth: NaN columns).

What a replayed log holds (for ``bench view`` and ``bench report``):

* topics: ``/nav/solution`` (the new solution, in the writer's 1 s batches, encoded by
  bench/log/copy.py), ``/events`` (the nav events, and one ``name="replay"`` event at t = 0 whose
  message is the label and whose data is the settings), ``/table/status``, ``/table/state`` and
  ``/gps/fix``: the inputs navigated on, copied verbatim from the source (the same schema, message bytes,
  log and publish times: ``RunLogWriter.write_encoded``), each fix in file order before the solution
  batches written after its delivery (as live: ``bench view`` holds a fix's velocity for the nav rows
  after it in file order). With ``--from-raw`` or ``--export-imu`` they are written through the
  writer's rows instead (every status column; a fix's ``quality`` only GPS or INVALID), after the
  solutions. No IMU blocks and no raw channels (they are the source log's).
* metadata ``rsins.run``: the writer's usual keys; copied from the source's rsins.run: ``leg``,
  ``rate_dps``, ``accel_dps2``, ``seed``, ``campaign``, ``campaign_file``; and ``replay`` = "true",
  ``replay_of`` (the source log, absolute path), ``replay_label`` (e.g. "replay of leg1.mcap (alignment
  30 s)" or "replay of leg1.mcap (nothing changed)"), ``replay_settings`` (JSON, as below).
* metadata ``rsins.replay``: ``label``; ``source_log`` (absolute), ``source_log_name``, ``source_leg``,
  ``source_seed``, ``source_campaign``, ``source_started_utc``; ``input`` ("decoded" or "raw");
  ``calibration_file`` (absolute, "" for the leg's own), ``calibration`` (repr of the calibration
  applied, "" for none), ``align_s``, ``coarse_align_s``, ``align_method``, ``changed`` (comma-separated:
  calibration, alignment_duration, align_method; "" for nothing changed), ``settings`` (JSON: lat_rad,
  lon_rad, height_m, imu_rate_hz, align_s, coarse_align_s, align_method, antenna_lever_arm_m,
  calibration, calibration_file, input, changed).
* attachments: the source's ``campaign/*.toml`` and ``imu_spec*`` (so a replay of a replay loads).

Verified bit for bit on virtual legs, a faulted one included (tests/bench/test_replay.py). Limits:
* A hardware log: the GPS driver's clock is the host's, so fixes go in the log's write order
  (publish times) instead; the table statuses there were delivered per service with the latest
  time shift, and the table rule above is not verified against a hardware leg.
* A fix's quality is rebuilt as GPS or INVALID for the nav loop (all it looks at); the solution is exact.
* The leg's duration (for the error window) comes from the run's summary.json beside the log,
  else from the campaign: a ``--duration`` override is only known through the former.
* A truncated log (a crashed run: no summary) is replayed as far as it reads, by a scan (each pass
  decompresses every chunk), with a one-line warning and ``source_truncated`` in the summary.
* The first read and navigation load the numba kernels from their cache (~0.5-1 s, once).
* Speed and memory: benchmarks/replay.py, figures in the README (Measured performance) and
  benchmarks/RESULTS.md.
"""
from __future__ import annotations

import math
import time
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bench import strict_json
from bench.log import (TOPIC_GPS_FIX, TOPIC_IMU_BLOCK, TOPIC_RAW_CAN, TOPIC_RAW_SERIAL_PREFIX, TOPIC_TABLE_STATE,
                       TOPIC_TABLE_STATUS, TOPIC_EVENTS,
                       NotMcapError, RunLogReader, RunLogWriter)
from bench.log.schema import CAN_FLAG_ERROR, CAN_FLAG_FD, CAN_FLAG_REMOTE
from drivers.interfaces import IMU_SAMPLE_DTYPE, FixQuality, GpsFix
from nav import earth
from nav.alignment import ALIGN_METHODS
from nav.loop import SOLUTION_COLUMNS, NavLoop, NavLoopConfig

_TOL_S = 1e-9


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "replay", help="run the nav loop again on a leg's log (IMU blocks, table statuses, GPS fixes)",
        description="Replays a leg log through the nav loop, optionally with another calibration, alignment "
                    "duration or method; writes OUT/replay.mcap and OUT/summary.json.")
    parser.add_argument("log", metavar="LOG.mcap")
    parser.add_argument("--calibration", metavar="FILE", help="IMU calibration TOML (IMU-spec form)")
    parser.add_argument("--alignment-duration", type=float, metavar="S", help="alignment duration, s")
    parser.add_argument("--align-method", choices=ALIGN_METHODS)
    parser.add_argument("-o", "--output", required=True, metavar="OUT",
                        help="output directory (new or empty: OUT/replay.mcap, OUT/summary.json) or a new "
                             "OUT.mcap (OUT.summary.json beside it)")
    parser.add_argument("--from-raw", action="store_true",
                        help="re-decode the logged raw serial bytes and CAN frames through the drivers' decoders "
                             "(automatic when the log has raw bytes but no decoded IMU blocks)")
    parser.add_argument("--export-imu", metavar="FILE.npz|FILE.csv",
                        help="also write the logged increments, table angle, the replay's nav solution and the "
                             "GPS fixes for another INS package (the format of `bench simulate --export-imu`)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(func=cmd_replay)


# ------------------------------------------------------------------ configuration
def leg_config(reader: RunLogReader) -> tuple[NavLoopConfig, dict]:
    """The leg's nav configuration as the runner built it (``run_leg``), from the campaign the log carries."""
    from bench.run.campaign import campaign_from_dict

    meta = reader.metadata().get("rsins.run", {})
    texts = [a for a in reader.attachments() if a.name.startswith("campaign/")]
    if not texts:
        raise ValueError("campaign: the log carries no campaign text (attachment campaign/*.toml): "
                         "latitude, longitude, IMU rate and alignment are unknown")
    data = texts[0].data
    text = data if isinstance(data, str) else data.decode()
    source = meta.get("campaign_file", "")
    base_dir = Path(source).parent if source else Path(".")
    try:
        campaign = campaign_from_dict(tomllib.loads(text), source or texts[0].name, text, base_dir)
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        raise ValueError(f"campaign: the attached campaign does not load: {exc}") from None
    hardware = _is_hardware_log(reader)
    lat, lon = (math.radians(x) for x in (campaign.start_deg() if not hardware else (campaign.lat_deg,
                                                                                      campaign.lon_deg)))
    cfg = NavLoopConfig(lat, lon, campaign.height_m, campaign.imu_rate_hz, align_s=campaign.alignment_s,
                        coarse_align_s=min(60.0, campaign.alignment_s / 2), calibration=campaign.calibration,
                        align_method=campaign.align_method, antenna_lever_arm_m=campaign.antenna_lever_arm_m)
    duration_s = _leg_duration(reader.path, campaign, meta.get("leg"))
    return cfg, {"campaign": campaign.name, "leg": meta.get("leg"), "hardware": hardware,
                 "campaign_file": source, "duration_s": duration_s}


def _is_hardware_log(reader: RunLogReader) -> bool:
    """Whether the leg ran on hardware: run_leg writes a "host" event at t = 0 there only, before the bench
    starts. Read from the first events (by the chunk index: the review chunks), not the whole topic."""
    for batches in reader.read_chunks([TOPIC_EVENTS]):
        for b in batches:
            for t, message in zip(np.asarray(b.log_time_ns).tolist(), b.messages):  # foxglove.Log messages
                if t > 0:
                    return False  # past the start: no host event
                if message.name == "host":
                    return True
    return False


def _leg_duration(path, campaign, leg: str | None) -> float | None:
    """The leg's navigation time: the run's summary.json beside the log (it knows a --duration override),
    else the campaign's leg; None when neither says (then every solution counts)."""
    summary = Path(path).parent / "summary.json"
    try:
        import json

        for rec in json.loads(summary.read_text()).get("legs", []):
            if Path(str(rec.get("log", ""))).name == Path(path).name and rec.get("duration_s") is not None:
                return float(rec["duration_s"])
    except (OSError, ValueError, AttributeError, TypeError):
        pass
    try:
        return float(campaign.legs[int(leg) - 1].duration_s)
    except (TypeError, ValueError, IndexError, AttributeError):
        return None


def replay_config(cfg: NavLoopConfig, calibration: str | None = None, alignment_s: float | None = None,
                  align_method: str | None = None) -> NavLoopConfig:
    changes = {}
    if calibration is not None:
        from bench.run.campaign import CampaignError, calibration_from_table

        path = Path(calibration)
        if not path.is_file():
            raise ValueError(f"--calibration: no such file: {calibration}")
        try:
            changes["calibration"] = calibration_from_table({"calibration": path.name}, path.parent)
        except CampaignError as exc:
            raise ValueError(f"--calibration: {str(exc).removeprefix('imu.calibration: ')}") from None
    if alignment_s is not None:
        if not (math.isfinite(alignment_s) and alignment_s > 0):
            raise ValueError(f"--alignment-duration: must be > 0 s, got {alignment_s:g}")
        changes["align_s"] = alignment_s
        changes["coarse_align_s"] = min(60.0, alignment_s / 2)
    if align_method is not None:
        changes["align_method"] = align_method
    return replace(cfg, **changes) if changes else cfg


def settings_of(cfg: NavLoopConfig) -> dict:
    cal = cfg.calibration
    return {"lat_rad": cfg.lat_rad, "lon_rad": cfg.lon_rad, "height_m": cfg.height_m, "imu_rate_hz": cfg.imu_rate_hz,
            "align_s": cfg.align_s, "coarse_align_s": cfg.coarse_align_s, "align_method": cfg.align_method,
            "antenna_lever_arm_m": list(cfg.antenna_lever_arm_m),
            "calibration": None if cal is None else repr(cal)}


# ------------------------------------------------------------------ the streams
def read_streams(reader: RunLogReader):
    """(IMU columns: time, dtheta (n,3), dv (n,3), block starts; table (time, angle, rate); GPS fixes)."""
    imu = {k: [] for k in ("device_time_s", "dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad",
                           "dv_x_mps", "dv_y_mps", "dv_z_mps", "sequence", "status", "temperature_c")}
    rows, table = [], {k: [] for k in ("time_s", "angle_rad", "rate_rad_s", *_TABLE_EXTRA)}
    imu_pub, gps_pub = [], []
    gps = {k: [] for k in _GPS_FIELDS}
    for batches in reader.read_chunks([TOPIC_IMU_BLOCK, TOPIC_TABLE_STATUS, TOPIC_GPS_FIX],
                                      fields={TOPIC_GPS_FIX: _GPS_FIELDS}):
        for b in batches:
            if b.topic == TOPIC_GPS_FIX:
                if not all(k in b.columns for k in _GPS_FIELDS):
                    gps = None
                gps_pub.append(np.asarray(b.publish_time_ns))
                if gps is not None:
                    for k in _GPS_FIELDS:
                        gps[k].append(np.asarray(b.columns[k]))
            elif b.topic == TOPIC_IMU_BLOCK:
                rows.append(np.asarray(b.rows))
                imu_pub.append(np.asarray(b.publish_time_ns))
                for k in imu:
                    imu[k].append(b.columns[k])
            else:
                for k in table:
                    column = b.columns.get(k)
                    n = len(b.columns["time_s"])
                    table[k].append(column if column is not None and len(column) == n else np.zeros(n, np.int64))
    cat = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in table.items()}
    # the IMU columns into the samples one at a time, each column's parts freed once copied: a 24 h leg
    # is 17 M samples, and every column whole at once beside the samples cost 1.4 GB more at the peak
    n_samples = sum(len(part) for part in imu["device_time_s"])
    samples = np.zeros(n_samples, IMU_SAMPLE_DTYPE)
    targets = {"device_time_s": samples["device_time_s"], "sequence": samples["sequence"],
               "status": samples["status"], "temperature_c": samples["temperature_c"]}
    for axis, s in enumerate("xyz"):
        targets[f"dtheta_{s}_rad"] = samples["dtheta_rad"][:, axis]
        targets[f"dv_{s}_mps"] = samples["dv_mps"][:, axis]
    for k, target in targets.items():
        start = 0
        for part in imu[k]:
            target[start:start + len(part)] = part
            start += len(part)
        imu[k] = None
    counts = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    bounds = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    statuses = np.stack([cat["time_s"], cat["angle_rad"], cat["rate_rad_s"]]) if len(cat["time_s"]) else \
        np.zeros((3, 0))
    fixes = _fixes_from_columns(gps)
    if fixes is None:  # a log without the exact numbers in the fixes' metadata: decode them one by one
        fixes = list(reader.gps_fixes())
    cat_pub = lambda parts: np.concatenate(parts) if parts else np.zeros(0, np.int64)  # noqa: E731
    published = (cat_pub(imu_pub), cat_pub(gps_pub))  # wall ns each was written: the order of delivery
    table_state = {k: cat[k] for k in _TABLE_EXTRA}  # mode, in_position, faults, ack_counter: copied, not navigated
    return Streams(samples, bounds, statuses, fixes, published, table_state)


_TABLE_EXTRA = ("mode", "in_position", "faults", "ack_counter")


_GPS_FIELDS = ("altitude", "velocity_x", "velocity_y", "velocity_z", "quality_invalid", "heading_rad",
               "heading_roll_rad", "heading_pitch_rad", "heading_valid", "time_s", "lat_rad", "lon_rad",
               "received_time_s", "hdop", "sigma_horizontal_m", "satellites")


def _fixes_from_columns(gps: dict | None) -> list[GpsFix] | None:
    """GpsFix per row, the numbers as RunLogWriter wrote them (repr: exact); None where the log lacks them.

    ``quality`` only keeps valid/invalid (all the nav loop looks at): GPS or INVALID."""
    table = _fix_table(gps)
    return None if table is None else _fixes_at(table, range(len(table["time_s"])))


def _fix_table(gps: dict | None) -> dict | None:
    """The fixes' columns as arrays (a fix's numbers only: 16 floats, not an object per fix held for the
    whole leg); None where the log lacks the exact numbers."""
    if gps is None:
        return None
    col = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in gps.items()}
    if np.isnan(col["time_s"]).any() or np.isnan(col["lat_rad"]).any() or np.isnan(col["lon_rad"]).any():
        return None
    col["satellites"] = np.nan_to_num(col["satellites"]).astype(int)
    return col


def _fixes_at(col: dict, idx) -> list[GpsFix]:
    """GpsFix of rows ``idx`` of a ``_fix_table``."""
    idx = np.asarray(idx, dtype=np.int64)
    opt = lambda x: None if x != x else x  # noqa: E731 - NaN: the fix has no such angle
    c = {k: v[idx].tolist() for k, v in col.items()}
    return [GpsFix(time_s=t, lat_rad=la, lon_rad=lo, height_m=h, vel_enu_mps=(ve, vn, vu),
                   quality=FixQuality.INVALID if bad else FixQuality.GPS, satellites=n, hdop=hd,
                   sigma_horizontal_m=sg, received_time_s=rt, heading_rad=opt(hr), heading_roll_rad=opt(rr),
                   heading_pitch_rad=opt(pr), heading_valid=bool(hv))
            for t, la, lo, h, ve, vn, vu, bad, n, hd, sg, rt, hr, rr, pr, hv in zip(
                c["time_s"], c["lat_rad"], c["lon_rad"], c["altitude"], c["velocity_x"], c["velocity_y"],
                c["velocity_z"], c["quality_invalid"], c["satellites"], c["hdop"], c["sigma_horizontal_m"],
                c["received_time_s"], c["heading_rad"], c["heading_roll_rad"], c["heading_pitch_rad"],
                c["heading_valid"])]


class Streams(NamedTuple):
    samples: np.ndarray  # IMU_SAMPLE_DTYPE, every logged sample
    bounds: np.ndarray  # block k is samples[bounds[k]:bounds[k + 1]]
    statuses: np.ndarray  # rows time, angle, rate; in the order delivered (and logged)
    fixes: list  # GpsFix, as logged
    published: tuple  # (IMU block publish times, GPS fix publish times), wall ns
    table_state: dict | None = None  # the statuses' mode, in_position, faults, ack_counter columns
    source: str = "decoded"  # "decoded" (the logged IMU/table/GPS channels) or "raw" (re-decoded bytes)


def replay(streams: Streams, cfg: NavLoopConfig, on_solutions=None, on_event=None,
           gps_order: str = "arrival", on_columns=None, column_arrays: bool = False) -> NavLoop:
    """Feed a new NavLoop as the live bench did; returns it (its events, stats, alignment).

    ``gps_order``: "arrival" puts a fix after the last block ending at or before its ``received_time_s``
    (the virtual bench: the driver's clock is the lockstep world's, the IMU time line); "publish" after
    the last block written before it (the log's publish times: wall time of each write, which the bench
    makes right after the nav loop took the data — the hardware bench, whose driver clock is the host's).
    The whole streams at once (``--from-raw``, ``--export-imu``); ``stream_replay`` reads them as it goes."""
    samples, bounds, statuses, fixes, (imu_pub, gps_pub) = streams[:5]
    nav = new_nav(cfg, on_solutions, on_event, on_columns, column_arrays)
    n_blocks = len(bounds) - 1
    publish = gps_order == "publish" and len(gps_pub) == len(fixes) and len(imu_pub) == n_blocks
    feeder = Feeder(nav, cfg, fix_keys(fixes, gps_pub if publish else None), lambda idx: [fixes[i] for i in idx],
                    publish)
    feeder.add_statuses(np.ascontiguousarray(statuses, dtype=float))
    feeder.add_blocks(samples, np.diff(bounds), imu_pub if publish else None)
    feeder.pump(final=True)
    return nav


def new_nav(cfg: NavLoopConfig, on_solutions=None, on_event=None, on_columns=None,
            column_arrays: bool = False) -> NavLoop:
    nav = NavLoop(cfg)
    if on_solutions is not None:
        nav.subscribe(on_solutions)
    if on_columns is not None:  # the solutions as columns (NavLoop.subscribe_columns): no objects built
        nav.subscribe_columns(on_columns, arrays=column_arrays)
    if on_event is not None:
        nav.subscribe_events(on_event)
    return nav


def fix_keys(fixes, gps_pub=None) -> np.ndarray:
    """Each fix's place on the blocks' key line: it goes after the last block whose key is <= it (arrival:
    block key = its last sample's time, fix key = ``received_time_s`` (else ``time_s``) + 1 ns; publish:
    both the log's publish times)."""
    if gps_pub is not None:
        return np.asarray(gps_pub, dtype=np.int64)
    arrival = np.array([f.received_time_s if math.isfinite(f.received_time_s) else f.time_s for f in fixes],
                       dtype=float)
    return arrival + _TOL_S


class Feeder:
    """The delivery rule of ``replay`` (module docstring), applied as the streams are read.

    Blocks wait until what goes before and after them is known: every table status up to one sample period
    past the block's end (known once a status later than that has been read: the statuses are in delivery
    order, their running maximum rises) and the next block's key (the fixes after a block are those with a
    key below the next block's). The fixes are known whole beforehand (their keys sorted once). What waits
    is bounded by how far the log's file order runs behind its time line (the writer's batches and flushes),
    or by a table silence: not by the leg's length."""

    def __init__(self, nav: NavLoop, cfg: NavLoopConfig, keys: np.ndarray, fixes_at, publish: bool = False):
        self.nav, self.fixes_at, self.publish = nav, fixes_at, publish
        self.lead_s = 1.0 / cfg.imu_rate_hz
        self.fix_order = np.argsort(keys, kind="stable")
        self.fix_list = self.fix_order.tolist()
        self.sorted_keys = keys[self.fix_order]
        self.next_fix = 0  # into fix_order
        self.statuses = np.zeros((3, 0))
        self.running = np.zeros(0)  # running maximum of the statuses' times
        self.base = 0  # index (in all statuses) of self.statuses[:, 0]
        self.sent = 0  # statuses delivered
        self.latest = -math.inf  # the running maximum so far
        self.blocks: list = []  # (samples, rows, keys) pieces not delivered yet; the first from row self.at
        self.block_at = 0  # next block of self.blocks[0]
        self.row_at = 0  # its first row
        self.started = False
        self.samples = 0
        self.n_blocks = 0
        # called with the indices (file order) of each group of fixes delivered, and the number of solutions
        # the nav loop has made since (the blocks after the group's, delivered in the same nav call)
        self.on_fixes = None
        self.on_delivered = None  # called after each nav call with its fixes marked

    def add_statuses(self, columns: np.ndarray) -> None:
        """(3, m): time, angle, rate, in delivery (log) order."""
        if columns.shape[1] == 0:
            return
        running = np.maximum.accumulate(np.concatenate(([self.latest], columns[0])))[1:]
        done = self.sent - self.base
        if done > 65536:  # forget what was delivered
            self.statuses, self.running, self.base = self.statuses[:, done:], self.running[done:], self.sent
        self.statuses = np.concatenate([self.statuses, columns], axis=1)
        self.running = np.concatenate([self.running, running])
        self.latest = float(running[-1])

    def add_blocks(self, samples: np.ndarray, rows: np.ndarray, keys: np.ndarray | None = None) -> None:
        """IMU blocks: ``samples`` (IMU_SAMPLE_DTYPE), block k of ``rows[k]`` samples; ``keys`` their
        publish times (the publish rule) or None (their last sample's time)."""
        rows = np.asarray(rows, dtype=np.int64)
        rows = rows[rows > 0]  # an empty block is not delivered (as the live bench: nothing to read)
        if len(rows) == 0:
            return
        ends = np.cumsum(rows)
        end_t = samples["device_time_s"][ends - 1]
        if keys is None:
            keys = end_t
        self.blocks.append((samples, ends - rows, ends, end_t, keys))

    def _fixes_below(self, key) -> None:
        stop = len(self.sorted_keys) if key is None else int(np.searchsorted(self.sorted_keys, key, side="left"))
        if stop > self.next_fix:
            self._deliver(stop)

    def _deliver(self, stop: int) -> None:
        """The fixes of sorted places next_fix..stop to the nav loop."""
        idx = sorted(self.fix_list[self.next_fix:stop])  # in logged order (one fix, mostly)
        self.nav.on_gps(self.fixes_at(idx))
        self.next_fix = stop
        if self.on_fixes is not None:
            self.on_fixes(idx, 0)

    def _deliver_blocks(self, samples, starts, ends, uptos: list, stops: list) -> None:
        """Blocks ``samples[starts[j]:ends[j]]``, each after the statuses up to ``uptos[j]`` and before the fixes
        of sorted places up to ``stops[j]`` (None: none), in one nav call (``NavLoop.on_imu_blocks``: as
        on_table_columns, on_imu, on_gps block by block); then each group's fixes marked (``on_fixes``)
        with the number of solutions made after it in the call."""
        sent0, fix0 = self.sent, self.next_fix
        status_ends = np.maximum.accumulate(np.maximum(np.asarray(uptos, dtype=np.int64), sent0)) - sent0
        stops = np.asarray([fix0 if s is None else s for s in stops], dtype=np.int64)
        fix_ends = np.maximum.accumulate(np.maximum(stops, fix0)) - fix0
        # each block's fixes in logged order (as _deliver): by block, then by file index
        groups = np.repeat(np.arange(len(starts)), np.diff(np.concatenate(([0], fix_ends))))
        order = np.asarray(self.fix_list[fix0:fix0 + int(fix_ends[-1])], dtype=np.int64)
        idx = order[np.lexsort((order, groups))].tolist()
        a = int(starts[0])
        bounds = np.concatenate((starts, ends[-1:])) - a
        made = self.nav.on_imu_blocks(samples[a:int(ends[-1])], bounds,
                                      self.statuses[:, sent0 - self.base:sent0 + int(status_ends[-1]) - self.base],
                                      status_ends, _FixView(self.fixes_at, idx), fix_ends)
        self.sent = sent0 + int(status_ends[-1])
        self.next_fix = fix0 + int(fix_ends[-1])
        if self.on_fixes is not None and idx:
            behind = int(made.sum()) - np.cumsum(made)  # solutions made after each block
            at = 0
            for j in np.flatnonzero(np.diff(np.concatenate(([0], fix_ends)))).tolist():
                self.on_fixes(idx[at:int(fix_ends[j])], int(behind[j]))
                at = int(fix_ends[j])
        if self.on_delivered is not None:
            self.on_delivered()

    def pump(self, final: bool = False) -> None:
        """Deliver every block whose surroundings are known (all of them when ``final``: the streams ended)."""
        if not self.started and (self.blocks or final):
            self.started = True
            if self.blocks:
                self._fixes_below(self.blocks[0][4][0])  # fixes before any block
        while self.blocks:
            # the ready blocks of the first piece at once (their status cuts and fix cuts vectorized)
            samples, starts, ends, end_t, keys = self.blocks[0]
            k0, n = self.block_at, len(starts)
            following = self.blocks[1][4][0] if len(self.blocks) > 1 else None
            thresholds = end_t[k0:] + (self.lead_s + _TOL_S)
            if final:
                ready = n - k0
            else:
                waiting = ~(self.latest > thresholds)  # its statuses are not all read yet
                ready = int(np.argmax(waiting)) if waiting.any() else n - k0
                if ready == n - k0 and following is None:
                    ready -= 1  # the piece's last block needs the next block's key
                if ready <= 0:
                    return
            uptos = (self.base + np.searchsorted(self.running, thresholds[:ready], side="right")).tolist()
            next_keys = keys[k0 + 1:k0 + ready + 1]
            stops = np.searchsorted(self.sorted_keys, next_keys, side="left").tolist()
            if len(stops) < ready:  # the piece's last block: the next piece's first key (None: the end)
                stops.append(None if following is None else
                             int(np.searchsorted(self.sorted_keys, following, side="left")))
            a, b = int(starts[k0]), int(ends[k0 + ready - 1])
            self._deliver_blocks(samples, starts[k0:k0 + ready], ends[k0:k0 + ready], uptos, stops)
            self.samples += b - a
            self.n_blocks += ready
            self.block_at += ready
            if self.block_at == n:
                self.blocks.pop(0)
                self.block_at = 0
        if final:
            self._fixes_below(None)


# ------------------------------------------------------------------ streaming from the log
# what the nav loop reads of a block (sequence, status and temperature are not: left undecoded, zero)
_IMU_FIELDS = ("device_time_s", "dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_mps", "dv_y_mps", "dv_z_mps")
_STATUS_FIELDS = ("time_s", "angle_rad", "rate_rad_s")
# copied verbatim into the replayed log (the inputs navigated on, as the leg logged them)
COPIED_TOPICS = (TOPIC_TABLE_STATUS, TOPIC_TABLE_STATE, TOPIC_GPS_FIX)


def source_schema(reader: RunLogReader, topic: str) -> tuple:
    """(schema name, schema encoding, schema data, message encoding) of ``topic`` in the source log."""
    channel, schema = reader.channel(topic)
    return (schema.name, schema.encoding, schema.data, channel.message_encoding) if schema is not None else \
        ("", "", b"", channel.message_encoding)


def batch_records(batch) -> list:
    """(topic, log time ns, publish time ns, payload) of a batch read with ``encoded=``."""
    return list(zip([batch.topic] * len(batch.messages), np.asarray(batch.log_time_ns).tolist(),
                    np.asarray(batch.publish_time_ns).tolist(), batch.messages))


class _FixRows:
    """GpsFix objects of a fix table's rows, made a window at a time (the fixes are asked for nearly in
    order, one or two a block: one call per fix would cost as much as the fix)."""

    def __init__(self, table: dict, window: int = 4096):
        self.table, self.window, self.n = table, window, len(table["time_s"])
        self.lo, self.hi, self.rows = 0, 0, []

    def __call__(self, idx) -> list[GpsFix]:
        out = []
        for i in idx:
            if not self.lo <= i < self.hi:
                self.lo, self.hi = i, min(self.n, i + self.window)
                self.rows = _fixes_at(self.table, range(self.lo, self.hi))
            out.append(self.rows[i - self.lo])
        return out


class _FixView:
    """The fixes of one nav call (rows ``idx`` of the leg's fixes, in delivery order) for
    ``NavLoop.on_imu_blocks``: GpsFix objects made only for a slice asked for (the per-block calls, the
    latest reference), and, over a ``_FixRows``, the numbers the nav loop reads as columns (``fix_columns``:
    one fix an object cost as much as the navigation of its second)."""

    def __init__(self, fixes_at, idx: list):
        self.fixes_at, self.idx, self.table = fixes_at, idx, None
        table = getattr(fixes_at, "table", None)
        if table is not None:
            self.table, self.rows = table, np.asarray(idx, dtype=np.int64)
            self.fix_columns = self._columns

    def __len__(self) -> int:
        return len(self.idx)

    def __getitem__(self, part: slice) -> list[GpsFix]:
        idx = self.idx[part]
        if not idx:
            return []
        # a few fixes (the last of a run): made alone, not in _FixRows' window of the ones after them
        return _fixes_at(self.table, idx) if self.table is not None and len(idx) < 4 else self.fixes_at(idx)

    def _columns(self, a: int, b: int) -> dict:
        """As the GpsFix of ``_fixes_at`` would give them (a NaN flag is true, as bool(NaN))."""
        rows, t = self.rows[a:b], self.table
        heading = t["heading_rad"][rows]
        return {"valid": t["quality_invalid"][rows] == 0,
                "heading": (t["heading_valid"][rows] != 0) & (heading == heading), "time_s": t["time_s"][rows],
                "lat_rad": t["lat_rad"][rows], "lon_rad": t["lon_rad"][rows], "vel_east_mps": t["velocity_x"][rows], "vel_north_mps": t["velocity_y"][rows]}


def read_fixes(reader: RunLogReader):
    """The GPS fixes (a pass of their own: the review chunks only, by the chunk index) as (fixes_at,
    count, arrival keys, publish times): their numbers as columns, the GpsFix objects made as delivered."""
    gps = {k: [] for k in _GPS_FIELDS}
    published = []
    for batches in reader.read_chunks([TOPIC_GPS_FIX], fields={TOPIC_GPS_FIX: _GPS_FIELDS}):
        for b in batches:
            published.append(np.asarray(b.publish_time_ns))
            if gps is not None and not all(k in b.columns for k in _GPS_FIELDS):
                gps = None
            if gps is not None:
                for k in _GPS_FIELDS:
                    gps[k].append(np.asarray(b.columns[k]))
    table = _fix_table(gps)
    published = np.concatenate(published) if published else np.zeros(0, np.int64)
    if table is None:  # a log without the exact numbers in the fixes' metadata: decoded one by one
        fixes = list(reader.gps_fixes())
        return (lambda idx: [fixes[i] for i in idx]), len(fixes), fix_keys(fixes), published
    rt, t = table["received_time_s"], table["time_s"]
    keys = np.where(np.isfinite(rt), rt, t) + _TOL_S
    return _FixRows(table), len(t), keys, published


class _ReviewCopies:
    """The leg's GPS fix and /table/state messages, read as the replay needs them (a pass of their own, by
    the chunk index, payloads only) and handed out in file order, to be copied verbatim."""

    def __init__(self, reader: RunLogReader):
        self.reader = reader
        topics = [TOPIC_GPS_FIX, TOPIC_TABLE_STATE]
        self.passes = reader.read_chunks(topics, fields={t: () for t in topics}, encoded=topics)
        self.pending: list = []  # records read, not handed out
        self.fixes = 0  # GPS fixes handed out
        self.schemas: dict = {}

    def _more(self) -> bool:
        batches = next(self.passes, None)
        if batches is None:
            return False
        records = []
        for b in batches:
            if b.topic not in self.schemas:
                self.schemas[b.topic] = source_schema(self.reader, b.topic)
            records += [(o, r) for o, r in zip(np.asarray(b.order).tolist(), batch_records(b))]
        records.sort(key=lambda x: x[0])  # file order across the topics
        self.pending.extend(r for _, r in records)
        return True

    def take(self, fixes: int | None) -> list:
        """The records up to and with the first ``fixes`` GPS fixes (None: all the rest)."""
        out = []
        while fixes is None or self.fixes < fixes:
            if not self.pending and not self._more():
                break
            k, n = 0, len(self.pending)
            while k < n and (fixes is None or self.fixes < fixes):
                if self.pending[k][0] == TOPIC_GPS_FIX:
                    self.fixes += 1
                k += 1
            out += self.pending[:k]
            del self.pending[:k]
        return out

    def close(self) -> None:
        self.passes.close()


def stream_replay(reader: RunLogReader, cfg: NavLoopConfig, sink: "SolutionSink | None" = None, on_columns=None,
                  on_event=None, gps_order: str = "arrival") -> tuple[NavLoop, "Feeder"]:
    """``replay`` from the log as it is read, in bounded memory: a pass over the review chunks for the GPS
    fixes' numbers, then the IMU blocks and table statuses a chunk group at a time, by the chunk index.
    With ``sink``: the solutions go to it, and the inputs into its log verbatim (the statuses as read;
    the fixes and /table/state by a third pass, in step, each before the solutions after its delivery)."""
    if sink is not None:
        on_columns = sink.add
    nav = new_nav(cfg, on_event=on_event, on_columns=on_columns, column_arrays=sink is not None)
    fixes_at, n_fixes, arrival, published = read_fixes(reader)
    publish = gps_order == "publish" and len(published) == n_fixes
    feeder = Feeder(nav, cfg, published if publish else arrival, fixes_at, publish)
    feeder.fixes = n_fixes
    feeder.table_statuses = 0
    if sink is not None:
        feeder.on_fixes = sink.mark_fixes
        feeder.on_delivered = sink.delivered
        sink.hold = True  # flushed by the feeder once a nav call's fixes are marked (delivered)
        sink.copies = _ReviewCopies(reader)
    copy = sink is not None
    status_schema = None
    n_fields = len(_IMU_FIELDS)
    try:
        for batches in reader.read_chunks([TOPIC_IMU_BLOCK, TOPIC_TABLE_STATUS],
                                          fields={TOPIC_IMU_BLOCK: _IMU_FIELDS, TOPIC_TABLE_STATUS: _STATUS_FIELDS},
                                          encoded=[TOPIC_TABLE_STATUS] if copy else ()):
            for b in batches:
                if b.topic == TOPIC_TABLE_STATUS:
                    if copy:
                        status_schema = status_schema or {TOPIC_TABLE_STATUS: source_schema(reader, b.topic)}
                        sink.log.write_encoded(batch_records(b), status_schema)
                    feeder.add_statuses(np.stack([np.asarray(b.columns[k], dtype=float) for k in _STATUS_FIELDS]))
                    feeder.table_statuses += len(b.columns["time_s"])
                    continue
                cols = b.columns
                if len(cols) < n_fields:
                    continue
                samples = np.zeros(len(cols["device_time_s"]), IMU_SAMPLE_DTYPE)
                samples["device_time_s"] = cols["device_time_s"]
                for axis, s in enumerate("xyz"):
                    samples["dtheta_rad"][:, axis] = cols[f"dtheta_{s}_rad"]
                    samples["dv_mps"][:, axis] = cols[f"dv_{s}_mps"]
                feeder.add_blocks(samples, b.rows, np.asarray(b.publish_time_ns) if publish else None)
            feeder.pump()
        feeder.pump(final=True)
        if sink is not None:
            sink.flush(final=True)
    finally:
        if sink is not None:
            sink.copies.close()
    return nav, feeder


# ------------------------------------------------------------------ from the raw bytes
class _ReplayClock:
    """The drivers' clock in a replay from raw bytes: the logged time of the bytes being decoded."""
    realtime = False

    def __init__(self):
        self.t = 0.0

    def now(self) -> float:
        return self.t


class _LoggedCanBus:
    """A python-can bus that receives the logged (received, not sent) frames, stepping the clock to each
    frame's logged time, and swallows what the driver sends (its heartbeat)."""

    def __init__(self, frames, clock: _ReplayClock):
        self._frames, self._clock = iter(frames), clock

    def recv(self, timeout=None):
        import can

        for f in self._frames:
            if f.is_tx:
                continue
            self._clock.t = f.time_s
            return can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=f.is_extended_id,
                               is_remote_frame=bool(f.flags & CAN_FLAG_REMOTE),
                               is_error_frame=bool(f.flags & CAN_FLAG_ERROR), is_fd=bool(f.flags & CAN_FLAG_FD),
                               timestamp=f.bus_time_s)
        return None

    def send(self, msg, timeout=None):
        pass

    def shutdown(self):
        pass


def has_raw(reader: RunLogReader, topics=None) -> dict:
    """Which raw channels the log has: {"imu": bool, "gps": bool, "can": bool}."""
    topics = reader.summary_topics() if topics is None else topics
    return {"imu": TOPIC_RAW_SERIAL_PREFIX + "imu" in topics, "gps": TOPIC_RAW_SERIAL_PREFIX + "gps" in topics,
            "can": TOPIC_RAW_CAN in topics}


def read_raw_streams(reader: RunLogReader) -> Streams:
    """The streams re-decoded from the logged bytes through the drivers' own decoders: the IMU's serial
    chunks through ``drivers.fog_imu`` (one block per chunk read, as ``FogImu.read_block``), the GPS's
    through ``NmeaGps.feed`` (at each chunk's logged time), the received CAN frames through
    ``Turntable920E`` (its DBC codec, its time unwrapping on the frames' logged times).

    Needs the raw serial channels (``[logging] raw_serial = true``); the table falls back to the decoded
    statuses when the log has no raw CAN."""
    from drivers.fog_imu.codec import FrameDecoder
    from drivers.gps_nmea.driver import NmeaGps

    raw = has_raw(reader)
    if not (raw["imu"] and raw["gps"]):
        missing = [p for p in ("imu", "gps") if not raw[p]]
        raise ValueError(f"--from-raw: the log has no raw serial bytes of the {' and '.join(missing)} "
                         f"(log them with [logging] raw_serial = true)")
    decoder = FrameDecoder()
    blocks = [b.samples for b in (decoder.feed(c.data) for c in reader.serial_chunks("imu")) if len(b)]
    samples = np.concatenate(blocks) if blocks else np.zeros(0, IMU_SAMPLE_DTYPE)
    bounds = np.concatenate([[0], np.cumsum([len(b) for b in blocks])]).astype(np.int64)
    clock = _ReplayClock()
    gps = NmeaGps("replay", clock=clock, reconnect_attempts=None)
    fixes = []
    for c in reader.serial_chunks("gps"):
        clock.t = c.time_s
        fixes.extend(gps.feed(c.data, c.time_s))
    if raw["can"]:
        from drivers.turntable_920e.driver import Turntable920E

        table = Turntable920E(bus=_LoggedCanBus(reader.can_frames(), clock), clock=clock, heartbeat="off")
        statuses = []
        while True:
            got = table.poll()
            if not got:
                break
            statuses.extend(got)
        cols = list(zip(*statuses)) if statuses else [()] * 7
        status_rows = np.array(cols[:3], dtype=float).reshape(3, -1)
        table_state = {k: np.array([int(x) for x in cols[i]], dtype=np.int64)
                       for i, k in zip((3, 4, 5, 6), _TABLE_EXTRA)}
    else:
        decoded = read_streams(reader)
        status_rows, table_state = decoded.statuses, decoded.table_state
    no_pub = np.zeros(0, np.int64)  # the publish-time rule needs the decoded channels: arrival order
    return Streams(samples, bounds, status_rows, fixes, (no_pub, no_pub), table_state, "raw")


# ------------------------------------------------------------------ what the replayed log says
REPLAY_METADATA = "rsins.replay"


def replay_label(src: Path, settings: dict) -> str:
    """"replay of leg1.mcap" and what changed, e.g. "replay of leg1.mcap (alignment 30 s, zero-velocity)"."""
    changed = settings.get("changed") or []
    parts = []
    if "calibration" in changed:
        parts.append(f"calibration {Path(settings.get('calibration_file') or '?').name}")
    if "alignment_duration" in changed:
        parts.append(f"alignment {settings['align_s']:g} s")
    if "align_method" in changed:
        parts.append(settings["align_method"])
    return f"replay of {src.name}" + (f" ({', '.join(parts)})" if parts else " (nothing changed)")


def replay_run_metadata(src: Path, source_run: dict, settings: dict, label: str) -> dict:
    """``rsins.run`` of the replayed log: the source leg's identity (so ``bench report`` finds its rate) and
    the replay's settings."""
    keep = {k: source_run[k] for k in ("leg", "rate_dps", "accel_dps2", "seed", "campaign", "campaign_file")
            if k in source_run}
    return {**keep, "replay": "true", "replay_of": str(src.resolve()), "replay_label": label,
            "replay_settings": strict_json.dumps(settings)}


def replay_metadata(src: Path, source_run: dict, settings: dict, label: str, source: str) -> dict:
    cal = settings.get("calibration_file")
    return {"label": label, "source_log": str(src.resolve()), "source_log_name": src.name,
            "source_leg": source_run.get("leg", ""), "source_seed": source_run.get("seed", ""),
            "source_campaign": source_run.get("campaign", ""), "source_started_utc": source_run.get("started_utc", ""),
            "input": source, "calibration_file": cal or "", "calibration": settings.get("calibration") or "",
            "align_s": repr(float(settings["align_s"])), "coarse_align_s": repr(float(settings["coarse_align_s"])),
            "align_method": settings["align_method"], "changed": ",".join(settings.get("changed") or []),
            "settings": strict_json.dumps(settings)}


def copy_inputs(log: RunLogWriter, streams: Streams, rows: int = 1024) -> None:
    """The replay's inputs into its log: the table statuses (every column) and the GPS fixes, as navigated.

    ~1000 rows a call: the writer cuts its pending rows into 1 s batches from the front of a list, so one
    call with the whole leg costs O(rows × batches) (65 536 rows a call: 1.6 s CPU for 2 h; 1024: 1.0 s)."""
    statuses, extra = streams.statuses, streams.table_state or {}
    for i in range(0, statuses.shape[1], rows):
        part = slice(i, i + rows)
        log.write_table_status_columns(
            time_s=statuses[0, part], angle_rad=statuses[1, part], rate_rad_s=statuses[2, part],
            **{k: np.asarray(extra[k][part]).astype(bool if k == "in_position" else np.int64)
               for k in _TABLE_EXTRA if k in extra and len(extra[k]) == statuses.shape[1]})
    log.write_gps_fixes(streams.fixes)


# ------------------------------------------------------------------ export for other tools
# bench/log/imu_export.py NAV_COLUMNS, from the nav loop's solution columns
_EXPORT_NAV = ("time_s", "lat_rad", "lon_rad", "height_m", "vel_east_mps", "vel_north_mps", "roll_rad", "pitch_rad",
               "heading_rad", "table_angle_rad", "position_error_north_m", "position_error_east_m", "status")


def table_angle_at(statuses: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The logged table angle (unwrapped: each step taken within ±π) interpolated to ``t``."""
    if statuses.shape[1] == 0:
        return np.full(len(t), np.nan)
    order = np.argsort(statuses[0], kind="stable")
    ts, angle = statuses[0][order], np.unwrap(statuses[1][order])
    return np.interp(t, ts, angle)


def export_log(path: str, streams: Streams, cfg: NavLoopConfig, nav_rows: np.ndarray, header: str,
               rows: int = 1 << 20) -> None:
    """``--export-imu`` from a log: bench/log/imu_export.py (the writer and format), no truth (NaN columns)."""
    from bench.log.imu_export import GPS_COLUMNS, NAV_COLUMNS, ImuExport

    samples = streams.samples
    n = len(samples)
    writer = ImuExport(path, n, header)
    try:
        for i in range(0, n, rows):
            part = samples[i:i + rows]
            t = part["device_time_s"]
            nan = np.full((len(part), 3), np.nan)
            writer.add(t, table_angle_at(streams.statuses, t), nan, nan, part["dtheta_rad"], part["dv_mps"])
        gps = np.array([(f.time_s, f.received_time_s, f.lat_rad, f.lon_rad, f.height_m, *f.vel_enu_mps,
                         1.0 if f.valid else 0.0, f.hdop, f.sigma_horizontal_m, f.satellites)
                        for f in streams.fixes], dtype=float).reshape(-1, len(GPS_COLUMNS))
        writer.close(tables={"nav": (NAV_COLUMNS, nav_rows), "gps": (GPS_COLUMNS, gps)})
    except OSError as exc:
        raise ValueError(f"--export-imu: cannot write {path}: {exc.strerror or exc}") from None


def _check_export(path: str | None) -> None:
    if path is None:
        return
    from bench.checks import check_writable

    if not path.endswith((".npz", ".csv")):
        raise ValueError(f"--export-imu: {path!r} must end in .npz or .csv")
    check_writable(path, "--export-imu")


# ------------------------------------------------------------------ the verb
def output_paths(output: str) -> tuple[Path, Path]:
    """(log, summary) of ``-o``: a directory (new or empty) gets ``replay.mcap`` and ``summary.json``;
    ``OUT.mcap`` (a new file) is the log itself, ``OUT.summary.json`` beside it."""
    out = Path(output)
    if out.suffix == ".mcap" and not out.is_dir():
        summary = out.with_suffix(".summary.json")
        for path in (out, summary):
            if path.exists():
                raise ValueError(f"-o/--output: {path} exists")
        if not out.parent.is_dir():
            raise ValueError(f"-o/--output: directory {out.parent} does not exist")
        return out, summary
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"-o/--output: {out} exists and is not an empty directory")
    return out / "replay.mcap", out / "summary.json"


class SolutionSink:
    """The replay's solutions into its log, and the summary's error figures (as LegStats: up to the leg's
    end, ``end``, once the alignment says when that is).

    Solutions are taken a few thousand rows at a time, cut into the writer's batches (1 s of log time)
    and encoded in one numba pass (bench/log/copy.py); with ``copies`` (the source's GPS fixes and
    /table/state, ``_ReviewCopies``), each fix goes in before the solution batches written after its
    delivery, as the live writer interleaved them (``bench view`` holds a fix's velocity for the nav rows
    after it in file order)."""

    def __init__(self, log: RunLogWriter, duration_s, keep_export: bool = False, rows: int = 16384):
        self.log, self.rows, self.keep_export = log, rows, keep_export
        self.copies: _ReviewCopies | None = None
        self.hold = False  # add never flushes (the feeder calls delivered)
        self.pending: list = [[] for _ in SOLUTION_COLUMNS]  # a column's pieces (arrays, lists), SOLUTION_COLUMNS
        self.pending_rows = 0
        self.rows_total = 0  # solutions so far
        self.carry: dict | None = None  # rows of a batch not full yet (numpy columns)
        self.carry_at = 0  # row index of its first row
        self.marks: list = []  # (rows_total when delivered, fixes up to and with it in file order)
        self.max, self.final, self.last, self.n, self.end = 0.0, math.nan, math.nan, 0, math.inf
        self.export: list = []  # NAV_COLUMNS rows for --export-imu

    def add(self, columns: dict) -> None:
        # a column's pieces: the nav loop's arrays as they come (a run of blocks each), lists (a block's)
        # onto one list (a list of floats converts to numpy at C speed; one small array a block cost ~20 µs,
        # as much as writing it)
        arrays = isinstance(columns["time_s"], np.ndarray)
        for k, pieces in zip(SOLUTION_COLUMNS, self.pending):
            if arrays:
                pieces.append(columns[k])
            elif pieces and isinstance(pieces[-1], list):
                pieces[-1].extend(columns[k])
            else:
                pieces.append(list(columns[k]))
        n = len(columns["time_s"])
        self.pending_rows += n
        self.rows_total += n
        if self.pending_rows >= self.rows and not self.hold:
            self.flush()

    def delivered(self) -> None:
        """What ``add`` defers while ``hold``: the marks of the fixes delivered among the rows are in."""
        if self.pending_rows >= self.rows:
            self.flush()

    def mark_fixes(self, idx: list, behind: int = 0) -> None:
        """Fixes ``idx`` were delivered before the last ``behind`` solutions added."""
        if self.copies is not None:
            self.marks.append((self.rows_total - behind, idx[-1] + 1))

    def _stats(self, cols: dict) -> None:
        t = cols["time_s"]
        e = cols["position_error_horizontal_m"]
        e = e[np.isfinite(e) & (t <= self.end + 1e-9)]
        if len(e):
            self.max, self.final = max(self.max, float(e.max())), float(e[-1])
        self.last = float(t[-1])
        self.n += len(t)

    def flush(self, final: bool = False) -> None:
        from bench.log.copy import encode_nav_batches, nav_batch_cuts
        from bench.log.proto import NavSolutionBatch
        from bench.log.schema import TOPIC_NAV_SOLUTION, seconds_to_ns

        new = None
        if self.pending_rows:
            new = {k: np.concatenate([np.asarray(p, dtype=np.int64 if k == "status" else float) for p in pieces])
                   for k, pieces in zip(SOLUTION_COLUMNS, self.pending)}
            new["position_error_horizontal_m"] = np.hypot(new["position_error_north_m"], new["position_error_east_m"])
            self.pending = [[] for _ in SOLUTION_COLUMNS]
            self.pending_rows = 0
            self._stats(new)
            if self.keep_export:
                self.export.append(np.column_stack([new[k] for k in _EXPORT_NAV]).astype(float))
        cols = new if self.carry is None else self.carry if new is None else \
            {k: np.concatenate([self.carry[k], new[k]]) for k in new}
        if cols is None:
            if final and self.copies is not None:
                self.log.write_encoded(self.copies.take(None), self.copies.schemas)
            return
        starts, ends = nav_batch_cuts(cols["time_s"], self.log.batch_span_s, self.log.max_batch_rows, final)
        batches = encode_nav_batches(cols, starts, ends)
        log_times = [seconds_to_ns(t) for t in cols["time_s"][starts].tolist()]
        now = time.time_ns()
        records = []
        marks, m = self.marks, 0
        for b, (end, data, log_time) in enumerate(zip(ends.tolist(), batches, log_times)):
            # a batch goes in when the row after it arrives (the writer's rule); the fixes delivered
            # before that row, before it (a forced last batch: after every fix)
            done_at = self.carry_at + end if not (final and b == len(batches) - 1) else math.inf
            while m < len(marks) and marks[m][0] <= done_at:
                records += self.copies.take(marks[m][1])
                m += 1
            records.append((TOPIC_NAV_SOLUTION, log_time, now, data))
        del marks[:m]
        if final and self.copies is not None:
            records += self.copies.take(None)
        if records:
            self.log.write_encoded(records, {TOPIC_NAV_SOLUTION: NavSolutionBatch,
                                             **(self.copies.schemas if self.copies is not None else {})})
        cut = int(ends[-1]) if len(ends) else 0
        n = len(cols["time_s"])
        self.carry = None if cut == n else {k: v[cut:] for k, v in cols.items()}
        self.carry_at += cut


def cmd_replay(args) -> int:
    src = Path(args.log)
    if not src.is_file():
        raise ValueError(f"log: no such file: {src}")
    log_path, summary_path = output_paths(args.output)
    export_path = getattr(args, "export_imu", None)
    _check_export(export_path)
    try:
        reader = RunLogReader(src)
        leg_cfg, leg = leg_config(reader)
    except NotMcapError as exc:
        raise ValueError(f"log: {src} is not an MCAP run log ({exc})") from None
    cfg = replay_config(leg_cfg, args.calibration, args.alignment_duration, args.align_method)
    settings = settings_of(cfg)
    settings["calibration_file"] = str(Path(args.calibration).resolve()) if args.calibration else None
    settings["changed"] = [name for name, value in (("calibration", args.calibration),
                                                    ("alignment_duration", args.alignment_duration),
                                                    ("align_method", args.align_method)) if value is not None]
    wall0 = time.perf_counter()
    from_raw = getattr(args, "from_raw", False)
    topics = reader.summary_topics()  # from the summary: no chunk read
    if not from_raw and TOPIC_IMU_BLOCK not in topics and any(has_raw(reader, topics).values()):
        from_raw = True  # nothing decoded to replay, only the bytes
    # the whole streams in memory for --from-raw (the drivers' decoders) and --export-imu (its file is
    # sized up front); else streamed from the log: bounded memory whatever the leg's length
    whole = from_raw or export_path is not None
    streams = (read_raw_streams(reader) if from_raw else read_streams(reader)) if whole else None
    settings["input"] = streams.source if whole else "decoded"
    read_s = time.perf_counter() - wall0
    log_path.parent.mkdir(parents=True, exist_ok=True)
    source_run = reader.metadata().get("rsins.run", {})
    label = replay_label(src, settings)
    log = RunLogWriter(log_path, raw_serial=False, raw_can=False,
                       metadata=replay_run_metadata(src, source_run, settings, label))
    log.add_metadata(REPLAY_METADATA, replay_metadata(src, source_run, settings, label, settings["input"]))
    for attachment in reader.attachments():  # the campaign and IMU spec: a replay of a replay finds its settings
        if attachment.name.startswith(("campaign/", "imu_spec")):
            log.add_attachment(attachment.name, attachment.data, attachment.media_type)
    log.write_event(0.0, label, name="replay", data=settings)
    duration_s = leg.get("duration_s")
    out = SolutionSink(log, duration_s, keep_export=export_path is not None)

    def on_event(ev):
        log.write_nav_event(ev)
        if ev.kind == "alignment" and duration_s is not None:  # as LegStats: the stop's seconds do not count
            out.end = ev.time_s + duration_s

    gps_order = "publish" if leg["hardware"] else "arrival"
    truncated = ""
    try:
        nav0 = time.perf_counter()
        if whole:
            nav = replay(streams, cfg, on_columns=out.add, on_event=on_event, gps_order=gps_order,
                         column_arrays=True)
            counts = {"samples": len(streams.samples), "blocks": len(streams.bounds) - 1,
                      "table_statuses": streams.statuses.shape[1], "gps_fixes": len(streams.fixes)}
        else:
            nav, feeder = stream_replay(reader, cfg, out, on_event=on_event, gps_order=gps_order)
            counts = {"samples": feeder.samples, "blocks": feeder.n_blocks, "table_statuses": feeder.table_statuses,
                      "gps_fixes": feeder.fixes}
            if reader.report is not None and not reader.report.complete:
                truncated = reader.report.stop_reason or "no footer"
        out.flush(final=True)
        nav_s = time.perf_counter() - nav0
        if whole:
            copy_inputs(log, streams)
        wall = time.perf_counter() - wall0
        if export_path is not None:
            from bench.log.imu_export import log_header_text

            header = log_header_text(src.name, cfg.imu_rate_hz, math.degrees(cfg.lat_rad), math.degrees(cfg.lon_rad),
                                     cfg.align_s, label)
            export_log(export_path, streams, cfg, np.concatenate(out.export) if out.export else np.zeros((0, 13)),
                       header)
        log.write_event(out.last if math.isfinite(out.last) else 0.0,
                        f"replay of {src.name}: {counts['samples']} samples", name="replay")
    finally:
        log.close()
    nav_start = nav.nav_start_time_s
    summary = {
        "source_log": str(src), "output": str(log_path), "settings": settings,
        "leg": leg, **counts,
        "solutions": out.n, "nav_start_s": nav_start,
        "duration_s": duration_s,
        "navigated_s": 0.0 if nav_start is None or not out.n else
        round(max(0.0, min(out.last, out.end) - nav_start), 6),
        "max_position_error_nmi": out.max / earth.NMI_M if out.n else None,
        "final_position_error_nmi": out.final / earth.NMI_M,
        "max_position_error_m": out.max if out.n else None, "final_position_error_m": out.final,
        "alignment": None if nav.alignment is None else nav.alignment.as_dict(),
        "nav_events": {k: sum(1 for e in nav.events if e.kind == k) for k in {e.kind for e in nav.events}},
        "wall_s": round(wall, 3), "read_s": round(read_s, 3), "nav_s": round(nav_s, 3),
        "samples_per_s": counts["samples"] / wall if wall > 0 else None,  # with the kernels' first load
        "nav_samples_per_s": counts["samples"] / nav_s if nav_s > 0 else None,
        "export_imu": export_path,
        "source_truncated": truncated or None,  # why the source log's readable part ends early (a crashed run)
    }
    summary_path.write_text(strict_json.dumps(summary, indent=2) + "\n")
    if getattr(args, "json", False):
        print(strict_json.dumps(summary, indent=2))
    else:
        print(f"replay of {src}: {summary['samples']} samples in {wall:.2f} s "
              f"({summary['samples_per_s'] or 0:,.0f} samples/s); max position error "
              f"{out.max / earth.NMI_M:.3f} nmi, final {out.final / earth.NMI_M:.3f} nmi; "
              f"navigated {summary['navigated_s']:.1f} s -> {log_path}")
    if truncated:
        import sys

        print(f"bench replay: warning: {src} is truncated ({truncated}): replayed its readable part, "
              f"{counts['samples']} samples", file=sys.stderr)
    return 0
