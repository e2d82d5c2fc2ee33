"""CAN output of the estimates (``dbc/canest.dbc``): encoder, E2E counter/CRC, TX safety, scheduling.

- :mod:`.outputs` — the output contract read from the DBC (estimate ↔ signal, units, valid bits)
- :mod:`.encoder` — estimates → payloads with COUNTER and CRC-8 SAE J1850
- :mod:`.safety` — TX whitelist, per-ID rate limits, listen-only and global enable; every frame passes it
- :mod:`.transmitter` — :class:`Gateway`, sends each message at its (capped) ``GenMsgCycleTime``
- :mod:`.freshness` — which inputs each estimate uses and until when they are fresh (valid bits follow them)
- :mod:`.rules` — at start: no output ID that an input DBC uses on the TX bus; the rate cap per message
"""
from .encoder import E2ECounter, Encoder, check_e2e
from .outputs import OutputMessage, build_outputs, default_output_dbc
from .safety import SafeTx, TxRule, TxSafety
from .transmitter import Gateway, GatewayError

__all__ = ["E2ECounter", "Encoder", "check_e2e", "OutputMessage", "build_outputs", "default_output_dbc",
           "SafeTx", "TxRule", "TxSafety", "Gateway", "GatewayError"]
