"""Running campaigns: the campaign file, the runner and its leg phases, the scheme executor, the
device-health monitor, and the record (LegRecord, the atomic strict-JSON summary)."""
