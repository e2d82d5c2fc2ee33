"""Shared helpers for the live-path tests (virtual and vcan)."""
import can

from conftest import RAV4


def rav4_messages(n):
    """The first ``n`` frames of the real drive on can0 that the RAV4 DBC knows, as can.Message."""
    import cantools

    db = cantools.database.load_file(str(RAV4 / "toyota_new_mc_pt_generated.dbc"), strict=False)
    known = {m.frame_id for m in db.messages}
    out = []
    for m in can.CanutilsLogReader(str(RAV4 / "can.log")):
        if m.channel == "can0" and m.arbitration_id in known:
            out.append(m)
            if len(out) >= n:
                break
    return out


def vcan_available(name="vcan0"):
    try:
        b = can.Bus(interface="socketcan", channel=name)
    except Exception:
        return False
    b.shutdown()
    return True
