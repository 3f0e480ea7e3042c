"""tegrastats' line format (JetPack 6 / L4T R36, and JetPack 5) parsed into RAM, swap and per-core CPU."""

from __future__ import annotations

import pytest

from edgeflow.sensing.monitor import TegrastatsParseError, parse_tegrastats_line

# Orin Nano 8 GB, JetPack 6 (R36): timestamp first, 6 cores, EMC/GR3D, temperatures, power rails.
ORIN_NANO_JP6 = (
    "12-14-2026 10:15:32 RAM 2345/7620MB (lfb 2x4MB) SWAP 12/3810MB (cached 3MB) "
    "CPU [12%@1510,5%@1510,98%@1510,3%@1510,0%@729,1%@729] EMC_FREQ 0%@2133 GR3D_FREQ 7% "
    "cpu@45.5C soc2@44.093C soc0@44.343C gpu@44.625C tj@46.031C soc1@44.031C "
    "VDD_IN 4500mW/4480mW VDD_CPU_GPU_CV 600mW/598mW VDD_SOC 1200mW/1195mW"
)
# Two cores offline (nvpmodel 7 W mode), no EMC field, NVDEC/VIC present.
ORIN_NANO_OFFLINE = (
    "12-14-2026 10:15:33 RAM 3001/7620MB (lfb 1x2MB) SWAP 0/3810MB (cached 0MB) "
    "CPU [40%@1113,22%@1113,off,off,17%@1113,9%@1113] GR3D_FREQ 0% NVDEC off VIC_FREQ 0%@115 "
    "cpu@41.2C tj@42.5C VDD_IN 3100mW/3100mW"
)
# JetPack 5 (Xavier NX): no timestamp, IRAM field, frequencies without a percent on GR3D.
XAVIER_JP5 = (
    "RAM 1734/6854MB (lfb 1x4MB) SWAP 0/3427MB (cached 0MB) IRAM 0/252kB(lfb 252kB) "
    "CPU [6%@1190,3%@1190,2%@1190,4%@1190,off,off] EMC_FREQ 0%@1600 GR3D_FREQ 0%@114 "
    "AUX@38C CPU@39.5C thermal@38.8C AO@38.5C GPU@37C PMIC@50C"
)


def test_orin_nano_jetpack6_line():
    s = parse_tegrastats_line(ORIN_NANO_JP6)
    assert (s.ram_used_mb, s.ram_total_mb) == (2345, 7620)
    assert (s.swap_used_mb, s.swap_total_mb, s.swap_cached_mb) == (12, 3810, 3)
    assert s.cpu_pct == (12, 5, 98, 3, 0, 1)
    assert s.cpu_mhz == (1510, 1510, 1510, 1510, 729, 729)
    assert s.cpu_peak_core_pct == 98
    assert s.cpu_all_core_pct == pytest.approx((12 + 5 + 98 + 3 + 0 + 1) / 6)
    assert s.gpu_pct == 7
    assert s.temps_c["cpu"] == 45.5 and s.temps_c["tj"] == pytest.approx(46.031)
    assert s.power_mw["VDD_IN"] == (4500, 4480) and s.power_mw["VDD_SOC"] == (1200, 1195)


def test_offline_cores_are_excluded_from_the_all_core_mean():
    s = parse_tegrastats_line(ORIN_NANO_OFFLINE)
    assert s.cpu_pct == (40, 22, None, None, 17, 9)
    assert s.cores_online == 4
    assert s.cpu_all_core_pct == pytest.approx((40 + 22 + 17 + 9) / 4)
    assert s.ram_used_mb == 3001 and s.swap_used_mb == 0
    assert "EMC" not in s.power_mw


def test_jetpack5_line_without_timestamp():
    s = parse_tegrastats_line(XAVIER_JP5)
    assert s.ram_used_mb == 1734 and s.cores_online == 4
    assert s.temps_c["CPU"] == 39.5 and s.temps_c["GPU"] == 37


@pytest.mark.parametrize(
    "line",
    ["", "hello world", "RAM 12/34MB but no cpu list", "CPU [1%@1] and no ram", "RAM 1/2MB CPU [12%@15x0]"],
)
def test_non_tegrastats_lines_are_one_line_errors(line):
    with pytest.raises(TegrastatsParseError) as exc:
        parse_tegrastats_line(line)
    assert "\n" not in str(exc.value)


def test_psutil_sampler_sees_this_process_burn_cpu():
    import threading
    import time

    from edgeflow.sensing.monitor import ResourceSampler, summarize_samples

    stop = threading.Event()

    def burn():
        while not stop.is_set():
            sum(range(10_000))

    t = threading.Thread(target=burn)
    with ResourceSampler(interval_ms=200, tegrastats="off") as sampler:
        t.start()
        time.sleep(1.2)
        stop.set()
        t.join()
    s = summarize_samples(sampler.samples)
    assert s["samples"] >= 4 and sampler.source == "psutil"
    # One busy thread: a good share of a core even on a machine others are loading.
    assert s["process_cpu_pct.peak"] > 25
    assert (
        0 < s["cpu_all_core_pct.mean"] <= 100
        and s["cpu_single_core_pct.peak"] >= s["cpu_all_core_pct.peak"] > 0
    )
    # The machine's "used" RAM excludes page cache, and a process's RSS counts its file-backed pages
    # (torch's mapped libraries): RSS can exceed "used" (measured 1770 vs 1667 MB late in the suite).
    assert s["rss_mb.peak"] > 10 and s["ram_used_mb.peak"] > 10
