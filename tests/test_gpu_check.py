"""benchmarks/gpu_check.sh, run unchanged on the CPU with a tiny budget: bench.speed's JSON, the standard-profile
rates of fdvl and idve_code (5 seeds in one process), the projected hours of the paper profile's Table 2."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "gpu_check.sh"
# bench.speed on 2x16 networks (its 2x256 grid, bf16 included, is test_speed's and the benchmark's)
TINY = ["--updates", "3", "--warm", "1", "--speed-seconds", "0.05", "--speed-ks", "1", "--speed-hidden", "16,16"]


def check(*args, timeout=600):
    return subprocess.run([str(SCRIPT), *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env={"PYTHON": sys.executable, "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1",
                               "MPLBACKEND": "Agg"})


def test_gpu_check_on_the_cpu_writes_rates_and_the_projection(tmp_path):
    r = check("--device", "cpu", *TINY, "--results", str(tmp_path))
    assert r.returncode == 0, r.stderr
    [path] = (tmp_path / "speed").glob("gpu_check-cpu-*.json")
    out = json.loads(path.read_text())
    assert set(out["rates"]) == {"fdvl", "idve_code"}
    for rate in out["rates"].values():
        assert rate["updates"] == 3 and rate["updates_per_s"] > 0 and rate["seeds"] == 5
    proj = out["projection"]
    assert proj["paper_steps"] == 1_000_000 and proj["tasks"] == 4 and len(proj["hours_per_method"]) == 8
    expected = sum(4 * 1e6 / out["rates"][src]["updates_per_s"] / 3600 for src in proj["rate_of"].values())
    assert proj["table2_hours"] == pytest.approx(expected)
    assert out["bench_speed"]["device"] == "cpu" and out["bench_speed"]["best_aggregate_updates_per_s"] > 0
    assert out["bench_speed"]["hidden"] == [16, 16]
    assert "fdvl:" in r.stdout and "idve_code:" in r.stdout and "updates/s" in r.stdout
    assert f"{proj['table2_hours']:.1f} h of training" in r.stdout


@pytest.mark.parametrize("args,needle", [(["--device", "tpu"], "--device 'tpu'"), (["--updates", "0"], "must be > 0"),
                                         (["--speed-seconds", "x"], "not a number")])
def test_bad_arguments_one_line_exit_2_nothing_written(args, needle, tmp_path):
    r = check(*args, "--results", str(tmp_path), timeout=120)
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "speed").exists()


def test_no_cuda_here_is_one_line():
    import torch

    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    r = check("--device", "cuda", timeout=120)
    assert r.returncode == 2 and "no CUDA device here" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_its_output_is_not_committed():
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    r = subprocess.run(["git", "check-ignore", "-q", "results/speed/gpu_check-cpu-0.json"], cwd=ROOT)
    assert r.returncode == 0
