"""A leg whose log fails on a heartbeat's row (a full disk) stops cleanly without the table's watchdog.

The runner's guarded raw-CAN hook raises on the first failed write. A heartbeat's row is written
while the world takes the due beats; the driver keeps the error for its next poll
(``Turntable920E._heartbeat_sent``), so no beat is lost, and the table (whose watchdog latches a
fault after 0.5 s without one) raises no fault: the leg ends on the log's error alone.
"""
from __future__ import annotations

from bench.log.writer import RunLogWriter
from bench.run.campaign import campaign_from_dict
from bench.run.runner import RunOptions, run_campaign
from drivers.turntable_920e.codec import load_dbc

HEARTBEAT_ID = load_dbc().get_message_by_name("TT_Heartbeat").frame_id
DOC = {"name": "heartbeat-log-failure", "alignment": {"duration": "30s"},
       "legs": [{"rate_dps": 20.0, "accel_dps2": 5.6, "dwell_s": 10, "duration": "1m"}]}


def test_a_heartbeat_row_that_fails_to_write_costs_no_beat(tmp_path, monkeypatch):
    write = RunLogWriter.write_can_frame
    beats = []

    def failing(self, frame, *, time_s=None, bus=None, tx=None):
        if tx and getattr(frame, "arbitration_id", None) == HEARTBEAT_ID:
            beats.append(time_s)
            if len(beats) == 50:  # 5 s into the leg: homing done, during the alignment
                raise OSError(28, "No space left on device")
        return write(self, frame, time_s=time_s, bus=bus, tx=tx)

    monkeypatch.setattr(RunLogWriter, "write_can_frame", failing)
    leg = run_campaign(campaign_from_dict(DOC), RunOptions(run_dir=tmp_path / "run", seed=1))["legs"][0]
    assert len(beats) == 50  # the guard wrote nothing after the first error
    assert leg["status"] == "failed" and "No space left on device" in leg["cause"]
    assert leg["table_final_mode"] == "STOP"
    assert leg["counters"]["table_faults"] == 0  # on main before the fix: 1 (the watchdog's)
    assert leg["counters"]["table_events"] == {}
