"""The log's IMU block is serialized straight from the sample array (bench.log.writer.imu_block_message_bytes):
its bytes must be what protobuf's own serializer makes of the message built field by field, and decode to
the samples (here, beside the IMU path's other tests; the writer's own are in tests/bench/test_mcap_log.py)."""
from __future__ import annotations

import numpy as np
import pytest

from bench.log import proto
from bench.log.writer import imu_block_message_bytes
from drivers.interfaces import IMU_SAMPLE_DTYPE


def _samples(n: int, status) -> np.ndarray:
    rng = np.random.default_rng(n)
    s = np.zeros(n, IMU_SAMPLE_DTYPE)
    s["device_time_s"] = 1234.5 + np.arange(n) * 0.005
    s["dtheta_rad"] = rng.normal(0.0, 1e-4, (n, 3))
    s["dv_mps"] = rng.normal(0.0, 0.05, (n, 3))
    s["dv_mps"][0, 0] = -0.0  # the sign of zero is kept
    s["sequence"] = np.arange(n) % 128
    s["status"] = status if np.isscalar(status) else status[:n]
    s["temperature_c"] = rng.normal(25.0, 3.0, n)
    return s


@pytest.mark.parametrize("n", [1, 7, 200, 3000])
@pytest.mark.parametrize("status", ["valid", "any byte"])
def test_imu_block_bytes_are_protobufs(n, status):
    samples = _samples(n, 0x77 if status == "valid" else np.random.default_rng(0).integers(0, 256, 3000))
    reference = proto.ImuBlock(
        device_time_s=samples["device_time_s"].tolist(), dtheta_x_rad=samples["dtheta_rad"][:, 0].tolist(),
        dtheta_y_rad=samples["dtheta_rad"][:, 1].tolist(), dtheta_z_rad=samples["dtheta_rad"][:, 2].tolist(),
        dv_x_mps=samples["dv_mps"][:, 0].tolist(), dv_y_mps=samples["dv_mps"][:, 1].tolist(),
        dv_z_mps=samples["dv_mps"][:, 2].tolist(), sequence=samples["sequence"].tolist(),
        status=samples["status"].tolist(), temperature_c=samples["temperature_c"].tolist())
    data = imu_block_message_bytes(samples)
    assert data == reference.SerializeToString()
    back = proto.ImuBlock.FromString(data)
    assert np.array_equal(np.array(back.dv_x_mps), samples["dv_mps"][:, 0])
    assert np.signbit(back.dv_x_mps[0])
    assert list(back.status) == samples["status"].tolist() and list(back.sequence) == samples["sequence"].tolist()
    assert np.array_equal(np.array(back.temperature_c, dtype=np.float32), samples["temperature_c"])
