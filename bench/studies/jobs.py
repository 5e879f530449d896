"""The job engine of the studies: one pure fast-path run per job, on a local process pool or a
Dask cluster (``scheduler="tcp://HOST:PORT"``). Both call ``run_job`` on the same inputs, so their
results agree bit for bit; ``bench design`` and ``bench study`` both go through here."""
from __future__ import annotations

import math
import re
import sys
import time

import numpy as np

from nav.paper import HARBIN_LAT_DEG

DEFAULT_WORKERS = 2

_SCHEDULER_RE = re.compile(r"^tcp://(\[[0-9A-Fa-f:]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


def make_job(imu, scheme: str, rate_dps, accel_dps2, duration_s, imu_rate_hz, seed=0, dwell_s=45.0,
             lat_deg=HARBIN_LAT_DEG) -> dict:
    return {"imu": imu, "scheme": scheme, "rate_dps": float(rate_dps), "accel_dps2": accel_dps2,
            "dwell_s": float(dwell_s), "duration_s": float(duration_s), "imu_rate_hz": float(imu_rate_hz),
            "lat_deg": float(lat_deg), "seed": int(seed)}


def check_scheduler(value) -> str | None:
    if value is None:
        return None
    text = str(value).strip()
    m = _SCHEDULER_RE.match(text)
    if not m or not 0 < int(m.group(2)) < 65536:
        raise ValueError(f"scheduler: expected tcp://HOST:PORT, got {value!r}")
    return text


def job_scheme(job: dict):
    from sim_backends.motion import RotationScheme

    accel = math.inf if job["accel_dps2"] is None else math.radians(job["accel_dps2"])
    return RotationScheme(job["scheme"], math.radians(job["rate_dps"]), accel, job["dwell_s"])


def run_job(job: dict) -> dict:
    """One fast-path run (pure: the same job gives the same numbers in any process)."""
    from sim_backends.fast_path import SimulationConfig, simulate

    cfg = SimulationConfig(imu=job["imu"], scheme=job_scheme(job), duration_s=job["duration_s"],
                           imu_rate_hz=job["imu_rate_hz"], lat_rad=math.radians(job["lat_deg"]),
                           seed=job["seed"], output_rate_hz=1.0)
    res = simulate(cfg)
    err = res.position_error_m
    vh = np.hypot(res.velocity_error_enu_mps[:, 0], res.velocity_error_enu_mps[:, 1])
    from nav import earth
    return {
        "max_position_error_nmi": float(err.max() / earth.NMI_M),
        "final_position_error_nmi": float(err[-1] / earth.NMI_M),
        "max_velocity_error_mps": float(vh.max()),
        "final_heading_error_deg": float(math.degrees(res.heading_error_rad[-1])),
        "wall_s": float(res.wall_s),
        "samples": int(res.samples),
    }


def execute(jobs: list[dict], workers: int = DEFAULT_WORKERS, scheduler: str | None = None,
            progress=None) -> tuple[list[dict], dict]:
    """Run jobs in order on a local process pool, or on a Dask cluster; (results, timing)."""
    t0 = time.perf_counter()
    results: list = [None] * len(jobs)
    done = 0
    if scheduler:
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise ValueError("scheduler: dask.distributed is not installed (pip install dask distributed)") from None
        try:
            client = Client(scheduler, timeout=20, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"scheduler: cannot connect to {scheduler}: {exc}".splitlines()[0]) from None
        try:
            futures = client.map(run_job, jobs, pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for fut in as_completed(futures, loop=client.loop):
                results[index[fut.key]] = fut.result()
                done += 1
                if progress is not None:
                    progress(done / len(jobs))
            n_workers = len(client.scheduler_info().get("workers", {}))
        finally:
            client.close()
        engine = f"dask.distributed at {scheduler}"
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        n_workers = max(1, min(workers, len(jobs)))
        with ProcessPoolExecutor(max_workers=n_workers) as pool:
            futs = {pool.submit(run_job, j): i for i, j in enumerate(jobs)}
            for fut in as_completed(futs):
                results[futs[fut]] = fut.result()
                done += 1
                if progress is not None:
                    progress(done / len(jobs))
        engine = "local process pool (concurrent.futures)"
    wall = time.perf_counter() - t0
    cpu = sum(r["wall_s"] for r in results)
    return results, {"wall_s": round(wall, 2), "runs": len(jobs), "workers": n_workers, "engine": engine,
                     "run_seconds_sum": round(cpu, 2),
                     "samples_per_s_per_run": round(sum(r["samples"] for r in results) / cpu) if cpu > 0 else None}


def terminal_progress(label: str):
    """A progress callback: a live percentage on a terminal, nothing when piped (the summary says it all)."""
    if not sys.stderr.isatty():
        return None
    last = [-1]

    def show(f: float) -> None:
        pct = int(f * 100)
        if pct != last[0]:
            last[0] = pct
            sys.stderr.write(f"\r{label}: {pct:3d}%" + ("\n" if f >= 1 else ""))
            sys.stderr.flush()
    return show
