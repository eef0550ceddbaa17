"""What machine a profile ran on: CPU, GPU, Jetson release/power mode/clocks, memory."""
from __future__ import annotations

import os
import platform
import shutil
import subprocess
from pathlib import Path
from typing import Optional

COMMAND_TIMEOUT_S = 3.0


def _read(path: str) -> Optional[str]:
    try:
        return Path(path).read_text(errors="replace").strip("\x00\n ")
    except OSError:
        return None


def _run(cmd: list) -> Optional[str]:
    if shutil.which(cmd[0]) is None:
        return None
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else None


def rss_mb() -> float:
    """Resident set size of this process in MiB (Linux /proc; else the peak from getrusage)."""
    statm = _read("/proc/self/statm")
    if statm:
        return int(statm.split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def cpu_model() -> str:
    info = _read("/proc/cpuinfo") or ""
    for key in ("model name", "Hardware", "Model"):
        for line in info.splitlines():
            if line.startswith(key) and ":" in line:
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def jetson_info() -> Optional[dict]:
    """L4T release, power mode and clocks on a Jetson (None elsewhere); unreadable = None."""
    release = _read("/etc/nv_tegra_release")
    model = _read("/proc/device-tree/model")
    if release is None and not (model and "jetson" in model.lower()):
        return None
    info = {"model": model, "l4t": release.splitlines()[0] if release else None,
            "power_mode": None, "cpu_mhz": None, "gpu_mhz": None, "emc_mhz": None}
    q = _run(["nvpmodel", "-q"])
    if q:
        info["power_mode"] = " ".join(q.split())
    cpu = _read("/sys/devices/system/cpu/cpu0/cpufreq/scaling_cur_freq")
    if cpu and cpu.isdigit():
        info["cpu_mhz"] = int(cpu) / 1000.0
    for dev in sorted(Path("/sys/class/devfreq").glob("*")) if Path("/sys/class/devfreq").is_dir() else []:
        if "gpu" in dev.name or "gv11b" in dev.name or "ga10b" in dev.name:
            f = _read(str(dev / "cur_freq"))
            if f and f.isdigit():
                info["gpu_mhz"] = int(f) / 1e6
    emc = _read("/sys/kernel/debug/bpmp/debug/clk/emc/rate")
    if emc and emc.isdigit():
        info["emc_mhz"] = int(emc) / 1e6
    return info


def gpu_models() -> list:
    out = _run(["nvidia-smi", "--query-gpu=name,driver_version", "--format=csv,noheader"])
    return [line.strip() for line in out.splitlines()] if out else []


def host_info() -> dict:
    mem = _read("/proc/meminfo") or ""
    total = next((int(line.split()[1]) / 2**20 for line in mem.splitlines()
                  if line.startswith("MemTotal:")), None)
    return {"hostname": platform.node(), "os": platform.platform(), "python": platform.python_version(),
            "cpu": cpu_model(), "cpu_count": os.cpu_count(), "gpus": gpu_models(),
            "memory_gb": None if total is None else round(total, 1), "jetson": jetson_info()}
