"""The test log: one MCAP file per test (see ``schema`` for the contract)."""

from .reader import (
    Damage,
    LogData,
    SchemaError,
    open_log,
    read_cycles,
    read_events,
    read_metadata,
    read_sim,
)
from .schema import (
    CDR_HEADER,
    CYCLE_DTYPE,
    CYCLE_FIELDS,
    CYCLE_STRUCT,
    METADATA_NAME,
    SIM_DTYPE,
    SIM_FIELDS,
    SIM_STRUCT,
    TOPIC_CYCLE,
    TOPIC_EVENTS,
    TOPIC_SIM,
    decode_event_details,
    encode_event,
)
from .writer import LogWriter

__all__ = [
    "CDR_HEADER",
    "CYCLE_DTYPE",
    "CYCLE_FIELDS",
    "CYCLE_STRUCT",
    "METADATA_NAME",
    "SIM_DTYPE",
    "SIM_FIELDS",
    "SIM_STRUCT",
    "TOPIC_CYCLE",
    "TOPIC_EVENTS",
    "TOPIC_SIM",
    "Damage",
    "LogData",
    "LogWriter",
    "SchemaError",
    "decode_event_details",
    "encode_event",
    "open_log",
    "read_cycles",
    "read_events",
    "read_metadata",
    "read_sim",
]
