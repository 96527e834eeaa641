"""Where benchmark figures come from: the machine and the date, one line each.

Every table and plot on docs/benchmarks.md carries these strings, taken in
the run that measured it.
"""

from __future__ import annotations

import datetime
import os
import platform


def cpu_text() -> str:
    """'2 cores of AMD EPYC, Linux 6.x' (model name from /proc/cpuinfo)."""
    model = platform.processor() or "unknown CPU"
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{os.cpu_count()} cores of {model}, {platform.system()} {platform.release().split('-')[0]}"


def gpu_text() -> str:
    """The gpu module's backend and renderer, plus llvmpipe's thread count
    when Mesa renders on the CPU (bpy must already be imported)."""
    import gpu

    text = f"{gpu.platform.backend_type_get()} {gpu.platform.renderer_get()}"
    if "llvmpipe" in text.lower():
        threads = os.environ.get("LP_NUM_THREADS", str(os.cpu_count()))
        text += f" (software rasterizer on the CPU, {threads} threads)"
    return text


def today() -> str:
    return datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")


def load_text() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (5 min {five:.2f})"
