"""The machine identity in every store's provenance (curvao.store.origin)."""

from __future__ import annotations

from curvao.store.origin import cpu_model, describe_cpuinfo

ZEN4 = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 17
model name\t: AMD EPYC
stepping\t: 1
flags\t\t: fpu sse2 avx2 avx512f avx512bw

processor\t: 1
vendor_id\t: AuthenticAMD
cpu family\t: 26
model name\t: another CPU
"""


def test_the_first_processor_with_family_model_stepping_and_a_flags_hash():
    text = describe_cpuinfo(ZEN4)
    assert text.startswith("AMD EPYC (family 25, model 17, stepping 1, flags ")
    assert len(text.split("flags ")[1].rstrip(")")) == 8
    # the order of the flags does not matter, their set does
    shuffled = ZEN4.replace("fpu sse2 avx2 avx512f avx512bw", "avx512bw fpu avx2 sse2 avx512f")
    assert describe_cpuinfo(shuffled) == text


def test_one_model_name_with_other_vector_units_reads_differently():
    """Two machines that report the same generic name but round differently (AVX-512 or
    not) must not pass for one."""
    zen2 = ZEN4.replace("cpu family\t: 25", "cpu family\t: 23").replace(" avx512f avx512bw", "")
    assert describe_cpuinfo(zen2) != describe_cpuinfo(ZEN4)
    no_avx512 = ZEN4.replace(" avx512f avx512bw", "")
    assert describe_cpuinfo(no_avx512) != describe_cpuinfo(ZEN4)


def test_no_model_name_and_the_fallback():
    assert describe_cpuinfo("processor\t: 0\nflags\t: fpu\n") is None
    assert describe_cpuinfo("") is None
    assert cpu_model()  # this machine: /proc/cpuinfo or the platform string
