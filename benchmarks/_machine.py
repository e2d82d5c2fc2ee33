"""Where a benchmark ran: one line with the CPU model, cores, Python and kernel (figures in the
docs/ name the machine they come from). Imported by the scripts in this folder."""
from __future__ import annotations

import os
import platform


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (``platform.processor()`` elsewhere)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            for ln in fh:
                if ln.startswith("model name"):
                    return ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine(where: bool = False) -> str:
    """``CPU, N cores, Python X, Linux Y``; with ``where``, prefixed by ``host:`` or the QEMU VM
    of scripts/vcan-vm.sh (it sets CANEST_IN_VCAN_VM)."""
    line = (f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"{platform.system()} {platform.release()}")
    if not where:
        return line
    vm = os.environ.get("CANEST_IN_VCAN_VM")
    return ("QEMU VM (TCG, scripts/vcan-vm.sh): " if vm else "host: ") + line
