"""What this machine multiplies fast, as planning sees it: the value of ``precision: auto``.

The ``cpu`` profile trains its policies at ``precision: auto``; the planner asks a ``Host``
(the chooser the command line hands it, for its ``--device``) and writes the answer into the
params, so keys and manifests hold ``fp32`` or ``bf16``, never ``auto`` (docs/design.md §7.2,
"Precision by hardware"). The rule: bf16 where the hardware has bf16 matmul units, fp32
elsewhere, since an emulated bf16 update is 16–24× slower than fp32:

- ``--device cpu``: a CPU whose /proc/cpuinfo flags name ``amx_bf16`` or ``avx512_bf16``;
- ``--device cuda``: a CUDA device that multiplies bf16 natively (torch says so; torch is
  imported then);
- ``--device auto``: as cuda where there is a sign of a GPU (/proc/driver/nvidia, or
  ``nvidia-smi`` on PATH) and torch finds it, else as cpu. Without such a sign planning
  imports no torch.

No stage imports this module, so it is in no code fingerprint: the rule may change without
moving a key (a changed choice changes the params, and so the key, as a forced value would).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

from domain_pipe.store.plan import HostChoice

CPUINFO = Path("/proc/cpuinfo")
NVIDIA_DRIVER = Path("/proc/driver/nvidia")  # present where the NVIDIA kernel driver is loaded
BF16_UNITS = ("amx_bf16", "avx512_bf16")  # /proc/cpuinfo flags of native bf16 matmuls
PRECISION_OPTIONS = ("fp32", "bf16")  # what auto may become
EMULATED = "16–24× slower than fp32 (measured on an AVX2 Zen 3)"  # bf16 without the units
NO_UNITS = (
    "this CPU has no bf16 units — amx_bf16/avx512_bf16 — bf16 would be emulated, 16–24× slower"
)


def cpu_bf16_units(cpuinfo: Path | None = None) -> tuple[str, ...] | None:
    """The bf16 units (``BF16_UNITS``) the CPU's flags name, in that order; None where
    ``cpuinfo`` [default: /proc/cpuinfo] cannot be read (not Linux), so that nothing guesses."""
    try:
        text = (cpuinfo or CPUINFO).read_text()
    except OSError:
        return None
    line = next((line for line in text.splitlines() if line.startswith("flags")), "")
    flags = set(line.partition(":")[2].split())
    return tuple(unit for unit in BF16_UNITS if unit in flags)


def cpu_has_bf16_units(cpuinfo: Path | None = None) -> bool | None:
    """Whether the CPU multiplies bf16 natively (AMX or AVX512-BF16); None where ``cpuinfo``
    cannot be read (not Linux), so that no warning guesses."""
    units = cpu_bf16_units(cpuinfo)
    return None if units is None else bool(units)


def gpu_in_sight(
    driver: Path | None = None, which: Callable[[str], str | None] = shutil.which
) -> bool:
    """A sign of an NVIDIA GPU that costs no torch import: its kernel driver's /proc entry,
    or ``nvidia-smi`` on PATH."""
    return (driver or NVIDIA_DRIVER).exists() or which("nvidia-smi") is not None


def torch_cuda() -> tuple[bool, bool, str]:
    """(a CUDA device is available, it multiplies bf16 natively, its name), from torch."""
    import torch

    if not torch.cuda.is_available():
        return False, False, ""
    try:  # torch >= 2.3 counts emulated bf16 as supported unless asked not to
        bf16 = torch.cuda.is_bf16_supported(including_emulation=False)
    except TypeError:
        bf16 = torch.cuda.is_bf16_supported()
    return True, bool(bf16), torch.cuda.get_device_name()


class Host:
    """The chooser of params left at ``auto`` for runs on ``device`` (a ``HostChooser``:
    ``host("precision")`` is a ``HostChoice``, any other field None). It probes on its first
    question and remembers the answer (one probe per command, none where nothing is auto).

    Args:
        device: the command's ``--device``: auto | cpu | cuda.
        cpuinfo: where the CPU's flags are [default: /proc/cpuinfo].
        driver: the NVIDIA driver's /proc entry, a sign of a GPU [default: /proc/driver/nvidia].
        which: finds ``nvidia-smi`` on PATH (a sign of a GPU).
        cuda: () -> (available, native bf16, device name) [default: ``torch_cuda``].
    """

    def __init__(
        self,
        device: str = "auto",
        cpuinfo: Path | None = None,
        driver: Path | None = None,
        which: Callable[[str], str | None] = shutil.which,
        cuda: Callable[[], tuple[bool, bool, str]] | None = None,
    ):
        self.device = device
        self.cpuinfo = cpuinfo
        self.driver = driver
        self.which = which
        self.cuda = cuda or torch_cuda
        self._precision: HostChoice | None = None

    def __call__(self, field: str) -> HostChoice | None:
        return self.precision() if field == "precision" else None

    def precision(self) -> HostChoice:
        """bf16 where this device multiplies it natively, else fp32 (see the module)."""
        if self._precision is None:
            self._precision = self._choose_precision()
        return self._precision

    def _choose_precision(self) -> HostChoice:
        if self.device == "cuda" or (
            self.device == "auto" and gpu_in_sight(self.driver, self.which)
        ):
            available, bf16, name = self.cuda()
            if available:
                if bf16:
                    return _choice("bf16", f"the CUDA device ({name}) has bf16 matmuls")
                return _choice("fp32", f"the CUDA device ({name}) has no native bf16 matmuls")
            if self.device == "cuda":
                return _choice("fp32", "--device cuda: no CUDA device is available here")
        units = cpu_bf16_units(self.cpuinfo)
        if units is None:
            where = self.cpuinfo or CPUINFO
            return _choice("fp32", f"{where} cannot be read: this CPU's bf16 units are unknown")
        if units:
            return _choice("bf16", f"this CPU has {'/'.join(units)}")
        return _choice("fp32", NO_UNITS)


def _choice(value: str, reason: str) -> HostChoice:
    return HostChoice(value, reason, PRECISION_OPTIONS)
