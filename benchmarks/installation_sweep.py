"""What each installation term does to the 72 h position error at the paper's rates (docs/rate_design.md).

    .venv/bin/python benchmarks/installation_sweep.py                    # the docs table (40 runs of 72 h)
    .venv/bin/python benchmarks/installation_sweep.py --duration 6h      # quicker, same shape
    .venv/bin/python benchmarks/installation_sweep.py --scheduler tcp://127.0.0.1:8786

Eight-sequence, 45 s dwells, 100 Hz IMU, 45.7° N, seed 0, perfect alignment. For paper-group1 and
harbin-fog: the spec alone, with a [0.1, 0.05, 0] m lever arm, and with 1 ppm asymmetric z scale
factor; instantaneous rate steps and 5.6 °/s² (lever arm only). Prints one JSON row per run.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from bench.studies import jobs  # noqa: E402
from bench.units import parse_duration_s  # noqa: E402
from nav.paper import HARBIN_LAT_DEG  # noqa: E402
from nav.imu_spec import load_imu_spec

RATES_DPS = (7.2, 21.6, 45.0, 64.8)


def jobs(duration_s: float) -> tuple[list[dict], list[tuple]]:
    out, keys = [], []
    for spec_name in ("paper-group1", "harbin-fog"):
        base = load_imu_spec(spec_name)
        variants = {
            "none": base,
            "lever_arm_0.1m": base.replace(lever_arm=np.array([0.1, 0.05, 0.0])),
            "asym_sf_z_1ppm": base.replace(gyro_scale_factor_asym=np.array([0.0, 0.0, 1e-6])),
        }
        for name, imu in variants.items():
            for accel in ((None,) if name.startswith("asym") else (None, 5.6)):
                for rate in RATES_DPS:
                    out.append({"imu": imu, "scheme": "eight-sequence", "rate_dps": rate, "accel_dps2": accel,
                                "dwell_s": 45.0, "duration_s": duration_s, "imu_rate_hz": 100.0, "lat_deg": HARBIN_LAT_DEG,
                                "seed": 0})
                    keys.append((spec_name, name, accel, rate))
    return out, keys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", default="72h")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler", default=None)
    args = ap.parse_args(argv)
    todo, keys = jobs(parse_duration_s(args.duration))
    results, timing = jobs.execute(todo, args.workers, args.scheduler)
    for (spec, variant, accel, rate), r in zip(keys, results):
        print(json.dumps({"imu": spec, "variant": variant, "accel_dps2": accel, "rate_dps": rate,
                          "max_position_error_nmi": round(r["max_position_error_nmi"], 4),
                          "max_velocity_error_mps": round(r["max_velocity_error_mps"], 4)}))
    print(json.dumps({"timing": timing}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
