"""The run log: one MCAP file per leg, protobuf channels, a writer and a streaming reader.

Modules: ``schema`` (topics, records, errors), ``writer``, ``mcap_file`` (the MCAP records written
by hand, the bytes mcap-python's Writer writes at a tenth of its cost), ``reader``, ``container`` (the MCAP
records and chunks read by hand, for truncated files), ``columns`` (protobuf wire -> numpy),
``convert`` (log messages -> bench types), ``kernels`` (numba scans), ``proto`` (our schemas).

Channels (topic -> schema):

    /imu/block           rsins.ImuBlock          one message per decoded IMU block
    /table/status        rsins.TableStatusBatch  table status reports, batched (~1 s per message)
    /table/state         rsins.TableState        mode / in-position / fault changes
    /gps/fix             foxglove.LocationFix    GPS fixes (GpsFix fields LocationFix lacks in metadata)
    /nav/solution        rsins.NavSolutionBatch  nav solutions, batched (~1 s per message)
    /events              foxglove.Log            nav events, campaign events, operator messages
    /raw/can             rsins.CanFrameBatch     every CAN frame (received and sent), batched per bus
    /raw/serial/<port>   rsins.SerialChunk       serial bytes as read, per port (can be switched off)

Batching: the 100 Hz channels (table status, CAN) and the nav solutions are one
message per ~1 s of log time (``batch_span_s``) or ``max_batch_rows`` rows, each
field a packed array (as the IMU blocks): one message per row made a 72 h log
~60 M messages and ~170 s just to walk. A batch still is a plain protobuf message
whose repeated fields Rerun's and Foxglove's MCAP loaders show as queryable
columns. Rows wait in the writer until their batch is full or the next flush
deadline, whichever comes first, so a crash still loses at most that one second.
``RunLogReader.columns`` decodes batches straight into numpy arrays (no protobuf
objects) for the viewer and the report; ``table_statuses()``, ``can_frames()``,
``nav_solutions()`` yield one record per row as before.

Times: the MCAP log time is the device (or simulated) time of the measurement in
integer nanoseconds (of the first row for a batch); the publish time is the wall
time (Unix ns) it was written.

Chunk layout: the review topics (``REVIEW_TOPICS``: nav solutions, GPS fixes,
events, table state; ~8 % of a 200 Hz leg's bytes) wait in the writer until the
next flush and then go in a chunk of their own, after the chunk of the bulky ones
(IMU blocks, table status, raw CAN and serial). A chunk index entry lists a chunk's channels, so
``read_chunks`` on a complete file reads only the chunks holding a wanted topic:
``bench report`` skips the bulky ones. The two kinds' log-time ranges overlap
(allowed by MCAP); each topic still comes in time order, as it was written.

Crash safety: a background thread finishes the open chunks (zstd) and flushes them to
the OS at least every ``flush_interval_s`` of wall time, so a kill -9 loses at most
that much; ``close`` writes the summary and fsyncs. The reader walks records
itself (never loading the file) and stops cleanly at the first incomplete or
corrupt record, reporting what it recovered.
"""
from bench.log.columns import LOCATION_FIX_COLUMNS
from bench.log.reader import RunLogReader
from bench.log.schema import (
    REVIEW_TOPICS,
    TOPIC_EVENTS,
    TOPIC_GPS_FIX,
    TOPIC_IMU_BLOCK,
    TOPIC_NAV_SOLUTION,
    TOPIC_RAW_CAN,
    TOPIC_RAW_SERIAL_PREFIX,
    TOPIC_TABLE_STATE,
    TOPIC_TABLE_STATUS,
    CanFrameRecord,
    LogAttachment,
    LogBatch,
    LogColumns,
    LogEvent,
    LogMessage,
    LogTimeError,
    LogValue,
    NotMcapError,
    RecoveryReport,
    SerialChunkRecord,
    TableStateRecord,
    seconds_to_ns,
)
from bench.log.writer import RunLogWriter

__all__ = [
    "RunLogWriter", "RunLogReader", "RecoveryReport", "NotMcapError", "LogTimeError",
    "LogMessage", "LogValue", "LogColumns", "LogBatch", "LogAttachment", "LogEvent", "TableStateRecord", "CanFrameRecord",
    "SerialChunkRecord", "seconds_to_ns",
    "TOPIC_IMU_BLOCK", "TOPIC_TABLE_STATUS", "TOPIC_TABLE_STATE", "TOPIC_GPS_FIX", "TOPIC_NAV_SOLUTION",
    "TOPIC_EVENTS", "TOPIC_RAW_CAN", "TOPIC_RAW_SERIAL_PREFIX", "REVIEW_TOPICS", "LOCATION_FIX_COLUMNS",
]
