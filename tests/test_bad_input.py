"""Hostile input, table-driven: every case ends the command with exit status 2, a message naming the
user's field (not a derived one) and its bound, no traceback, and no file written."""

import pytest

from omnijax.schema import MAX_SAMPLES, MAX_SEED
from tuning import cli, io

SIM = "[sim]\nT = 1.0\ndt = 0.01\n"
MC = SIM + "[initial]\npose = [{uniform = [-0.5, 0.5]}, -0.2, 0.1]\n[sampling]\nn = 16\nchunk_size = 8\n"
TUNE = MC + '[cost]\ndelta = 0.05\n[tune]\nparams = ["kb"]\nbudget = 100\nn_val = 4\nn_test = 4\n'


def _nested(open_, close, depth):
    return "x = " + open_ * depth + ("1" if "{" in open_ else "") + close * depth + "\n"


# name: (config text or bytes, argv after the config, the text the message must hold)
CASES = {
    "not UTF-8": (b"[sim]\nT = 1.0 # \xff\xfe\n", ["simulate"], "not UTF-8 text (byte 0xff at offset 16)"),
    "20,000-deep arrays": (_nested("[", "]", 20_000), ["simulate"], "nested too deep"),
    "3,000-deep inline tables": (_nested("{a = ", "}", 3_000), ["simulate"], "nested too deep"),
    "a string for tune.alpha": (TUNE.replace("[tune]\n", '[tune]\nalpha = "x"\n'), ["tune"], "tune.alpha = 'x'"),
    "a list for tune.alpha": (TUNE.replace("[tune]\n", "[tune]\nalpha = [1, 2]\n"), ["tune"], "tune.alpha = [1, 2]"),
    "a string for cost.delta": (TUNE.replace("delta = 0.05", 'delta = "x"'), ["tune"], "cost.delta = 'x'"),
    "a list for cost.delta": (TUNE.replace("delta = 0.05", "delta = [1]"), ["tune"], "cost.delta = [1]"),
    "a BOM, then a bool for sim.T": (b"\xef\xbb\xbf[sim]\nT = true\n", ["simulate"], "sim.T = True must be"),
    "T = 1e308, dt = 1e307": ("[sim]\nT = 1e308\ndt = 1e307\n", ["simulate"], "sim.T = 1e+308: the reference over"),
    "a bool for sim.T": ("[sim]\nT = true\n", ["simulate"], "sim.T = True must be a number"),
    "dt = 1e-308": ("[sim]\nT = 1.0\ndt = 1e-308\n", ["simulate"], "sim.T = 1.0 and sim.dt = 1e-308"),
    "T = 1e308": ("[sim]\nT = 1e308\ndt = 0.01\n", ["simulate"], "sim.T = 1e+308 and sim.dt = 0.01 give T / dt = inf"),
    "T = 1e9": ("[sim]\nT = 1e9\n", ["simulate"], "more than the 1e+07 a rollout may take"),
    "T = 1e6 in mc": (MC.replace("T = 1.0", "T = 1e6"), ["mc"], "sim.T = 1000000.0 and sim.dt = 0.01"),
    "seed 2^64": (MC + f"seed = {2**64}\n", ["mc"], f"sampling.seed = {2**64} must be <= {MAX_SEED}"),
    "--seed 2^64": (MC, ["mc", "--seed", str(2**64)], "sampling.seed (--seed) = 18446744073709551616 must be <="),
    "--seed 1e23": (MC, ["mc", "--seed", "1e23"], "argument --seed: invalid int value: '1e23'"),
    "noise_seed 2^70": (SIM + f"[disturbance]\nnoise_seed = {2**70}\n", ["simulate"], "disturbance.noise_seed = "),
    "tune seed 2^64": (TUNE, ["tune", "--seed", str(2**64)], "tune.seed (--seed) = 18446744073709551616 must be <="),
    "noise_terms 1e9": (MC + "[disturbance]\nnoise_terms = 1000000000\n", ["mc"], "disturbance.noise_terms ="),
    "--budget 0": (TUNE, ["tune", "--budget", "0"], "tune.budget (--budget) = 0 must be >= 1"),
    "--budget -3": (TUNE, ["tune", "--budget", "-3"], "tune.budget (--budget) = -3 must be >= 1"),
    "--steps (gone)": (TUNE, ["tune", "--steps", "0"], "unrecognized arguments: --steps 0"),
    "tune.n_test past the indices": (TUNE.replace("n_test = 4", f"n_test = {2**31}"), ["tune"], "tune.n_test = "),
    "n = 10^12": (
        MC.replace("n = 16", "n = 1000000000000"),
        ["mc"],
        f"sampling.n = 1000000000000 must be <= {MAX_SAMPLES}",
    ),
    "--n 2^31 + 16": (MC, ["mc", "--n", str(2**31 + 16)], f"sampling.n (--n) = 2147483664 must be <= {MAX_SAMPLES}"),
    "a chunk larger than memory": (
        MC.replace("n = 16", "n = 100000000").replace("chunk_size = 8", "chunk_size = 100000000"),
        ["mc"],
        "sampling.chunk_size = 100000000 needs about",
    ),
    "trajectories larger than memory": (
        MC.replace("T = 1.0", "T = 50000.0") + "trajectories = 16\n",
        ["mc"],
        "sampling.trajectories = 16: 16 saved trajectories of sim.T / sim.dt = 5000000 steps",
    ),
    "--pwc-intervals past the steps": (
        MC,
        ["falsify", "--d-max", "1", "--pwc-intervals", "1000000000"],
        "--pwc-intervals = 1000000000 must be <= sim.T / sim.dt = 100",
    ),
    "--starts larger than memory": (MC, ["falsify", "--starts", "1000000000"], "--starts = 1000000000 needs about"),
    "--tune-rounds -1": (MC, ["falsify", "--tune-rounds", "-1"], "--tune-rounds = -1 must be >= 1"),
    "--cpu-devices -1": (SIM, ["simulate", "--cpu-devices", "-1"], "argument --cpu-devices: -1 must be >= 1"),
    "--cpu-devices 0": (SIM, ["simulate", "--cpu-devices", "0"], "argument --cpu-devices: 0 must be >= 1"),
    # The chance constraint (tuning.tune.chance) and the sensing distributions it tunes over.
    "tune.max_violation = 0": (TUNE + "max_violation = 0\n", ["tune"], "tune.max_violation = 0.0 must lie in (0, 1)"),
    "tune.max_violation = 1": (TUNE + "max_violation = 1\n", ["tune"], "tune.max_violation = 1.0 must lie in (0, 1)"),
    "tune.confidence = 1": (
        TUNE + "max_violation = 0.01\nconfidence = 1.0\n",
        ["tune"],
        "tune.confidence = 1.0 must lie in (0, 1)",
    ),
    "tune.confidence = 0": (TUNE + "max_violation = 0.01\nconfidence = 0\n", ["tune"], "tune.confidence = 0.0 must"),
    "a chance constraint with risk = cvar_cost": (
        TUNE + 'max_violation = 0.01\nrisk = "cvar_cost"\n',
        ["tune"],
        "tune.risk = 'cvar_cost' with tune.max_violation = 0.01",
    ),
    "a sensing distribution in continuous mode": (
        TUNE + "[sensing]\npose_noise_std = [{uniform = [0.0, 0.05]}, 0.0, 0.0]\n",
        ["tune"],
        "[sensing] needs sim.mode = 'sampled', not 'continuous'",
    ),
    "a sampled delay in continuous mode": (
        TUNE + "[sensing]\ndelay_periods = {integers = [0, 6]}\n",
        ["tune"],
        "[sensing] needs sim.mode = 'sampled', not 'continuous'",
    ),
    "a uniform delay": (
        MC.replace("[sim]\n", '[sim]\nmode = "sampled"\n') + "[sensing]\ndelay_periods = {uniform = [0, 6]}\n",
        ["mc"],
        "sensing.delay_periods = {uniform = ...}: an integer field; its distribution is {integers = [lo, hi]}",
    ),
    "a delay of fractional periods": (
        MC.replace("[sim]\n", '[sim]\nmode = "sampled"\n') + "[sensing]\ndelay_periods = {integers = [0, 2.5]}\n",
        ["mc"],
        "sensing.delay_periods.integers = [0.0, 2.5]: needs integers 0 <= lo <= hi",
    ),
    "an unknown delay start": (
        MC.replace("[sim]\n", '[sim]\nmode = "sampled"\n') + '[sensing]\ndelay_periods = 2\ndelay_start = "late"\n',
        ["mc"],
        "sensing.delay_start = 'late' must be one of",
    ),
    "a 10^6-entry list": ("[gains]\nka = [" + ", ".join(["1.0"] * 10**6) + "]\n", ["simulate"], "gains.ka = [1.0, "),
}


def _files(folder):
    return sorted(p.relative_to(folder) for p in folder.rglob("*"))


def _main(argv, capsys) -> tuple[int, str]:
    """cli.main's exit status and stderr; argparse's refusals exit through SystemExit(2)."""
    try:
        rc = cli.main(argv)
    except SystemExit as e:
        rc = e.code
    return rc, capsys.readouterr().err


# Two cases spend seconds building their input (a 10^6-entry list, a chunk estimate compiled): slow.
SLOW_CASES = ("a 10^6-entry list", "trajectories larger than memory")


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_CASES else n for n in CASES])
def test_bad_input_is_refused_with_the_field_named_and_nothing_written(name, tmp_path, capsys):
    text, argv, expected = CASES[name]
    cfg = tmp_path / "config.toml"
    cfg.write_bytes(text if isinstance(text, bytes) else text.encode())
    before = _files(tmp_path)
    rc, err = _main([argv[0], "--config", str(cfg), "--out", str(tmp_path / "out"), *argv[1:]], capsys)
    assert rc == 2, err
    assert expected in err, err
    assert "Traceback" not in err and len(err) < 1000
    assert err.strip().splitlines()[-1].startswith("omnijax") and ": error: " in err, err
    assert _files(tmp_path) == before


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["study", "--scale", "1e9", "--out", "{out}"], "--scale = 1000000000.0 gives study.n_mc x scale = "),
        (["simulate", "--config", "/dev/zero"], "/dev/zero: larger than 16 MiB, the most a config file may hold"),
        (["simulate", "--config", "."], ".: cannot read: Is a directory"),
        (["export-sample", "{run}", "3"], "samples.npz: cannot read it as .npz"),
        (["falsify", "--config", "{cfg}", "--out", "{file}"], "is a file, not a folder: use another --out"),
        (["mc", "--config", "{cfg}", "--out", "{file}"], "is a file, not a folder: use another --out"),
        (["simulate", "--config", "{sim}", "--out", "{file}"], "existing.txt: File exists"),
    ],
)
def test_bad_files_are_refused_with_the_file_named(argv, expected, tmp_path, capsys):
    cfg = tmp_path / "config.toml"
    cfg.write_text(MC)
    existing = tmp_path / "existing.txt"
    existing.write_text("not a folder")
    run = tmp_path / "run"  # a Monte Carlo folder whose samples.npz was cut short
    run.mkdir()
    io.write_json(run / "manifest.json", {"config": {}})
    (run / "samples.npz").write_bytes(b"PK\x03\x04 cut short")
    sim = tmp_path / "sim.toml"
    sim.write_text(SIM)
    before = _files(tmp_path)
    fill = {"cfg": str(cfg), "sim": str(sim), "file": str(existing), "run": str(run), "out": str(tmp_path / "o")}
    rc, err = _main([a.format(**fill) for a in argv], capsys)
    assert rc == 2, err
    assert expected in err and "Traceback" not in err, err
    assert _files(tmp_path) == before
