"""CAN output of the estimates (``dbc/canest.dbc``): encoder, E2E counter/CRC, TX safety, scheduling.

- :mod:`.outputs` — the output contract read from the DBC (estimate ↔ signal, units, valid bits)
- :mod:`.encoder` — estimates → payloads with COUNTER and CRC-8 SAE J1850
- :mod:`.safety` — TX whitelist, per-ID rate limits, listen-only and global enable; every frame passes it
- :mod:`.transmitter` — :class:`Gateway`, sends each message at its ``GenMsgCycleTime``
"""
from .encoder import E2ECounter, Encoder, check_e2e
from .outputs import OutputMessage, build_outputs, default_output_dbc
from .safety import SafeTx, TxRule, TxSafety
from .transmitter import Gateway, GatewayError

__all__ = ["E2ECounter", "Encoder", "check_e2e", "OutputMessage", "build_outputs", "default_output_dbc",
           "SafeTx", "TxRule", "TxSafety", "Gateway", "GatewayError"]
