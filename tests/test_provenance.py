"""What a record says about where it was made (core/provenance.py)."""

import builtins
import io

from core import provenance


def test_machine_names_the_cpu_and_its_vector_extensions(monkeypatch):
    cpuinfo = ("processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R) Platinum 8480+\n"
               "flags\t\t: fpu sse2 avx2 avx512f amx_tile amx_bf16 avx512_bf16\n\nprocessor\t: 1\n")
    real_open = builtins.open
    monkeypatch.setattr(builtins, "open", lambda p, *a, **k: io.BytesIO(cpuinfo.encode())
                        if str(p) == "/proc/cpuinfo" else real_open(p, *a, **k))
    provenance.machine.cache_clear()
    try:
        m = provenance.machine()
    finally:
        provenance.machine.cache_clear()
    assert m["cpu"] == "Intel(R) Xeon(R) Platinum 8480+"
    assert m["isa"] == ["avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16"]
    assert isinstance(m["logical_cpus"], int) and m["arch"]


def test_machine_without_cpuinfo_still_answers(monkeypatch):
    def no_file(p, *a, **k):
        raise FileNotFoundError(p)

    monkeypatch.setattr(builtins, "open", no_file)
    provenance.machine.cache_clear()
    try:
        m = provenance.machine()
    finally:
        provenance.machine.cache_clear()
    assert m["isa"] == [] and "cpu" in m


def test_this_machine():
    m = provenance.machine()
    assert m["logical_cpus"] >= 1 and isinstance(m["isa"], list)
    assert provenance.provenance()["machine"] == m
