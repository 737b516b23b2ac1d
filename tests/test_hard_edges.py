"""Hard edges of the command line and the files it reads: every input ``check`` accepts runs, everything
else is refused in one line (exit 2) -- quickly, before it is read whole, allocated or run."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import tomli_w

from mixflow.cli import main
from mixflow.generate import generate

from .conftest import PAPER, SUBPROCESS_ENV


def _cli(*argv, timeout=60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mixflow.cli", *argv],
        capture_output=True,
        text=True,
        env=SUBPROCESS_ENV,
        timeout=timeout,
    )


def _one_line(r: subprocess.CompletedProcess, *words) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    for w in words:
        assert w in r.stderr, (w, r.stderr)
    return lines[0]


# --------------------------------------------------------------------------- files that are not scenario files


def test_a_fifo_is_refused_at_once(tmp_path):
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)  # nobody writes to it: reading it would block forever
    t0 = time.monotonic()
    _one_line(_cli("check", str(fifo), timeout=30), str(fifo), "(file)", "FIFO", "regular file")
    assert time.monotonic() - t0 < 20


@pytest.mark.parametrize("target", ["/dev/zero", "/dev/null"])
def test_a_link_to_a_device_is_refused_before_reading(tmp_path, capsys, target):
    link = tmp_path / "s.toml"
    link.symlink_to(target)
    t0 = time.monotonic()
    assert main(["check", str(link)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "character device" in err and str(link) in err, err
    assert time.monotonic() - t0 < 2.0  # not read at all (/dev/zero never ends)


def test_a_huge_sparse_file_is_refused_by_its_size_before_reading(tmp_path, capsys):
    p = tmp_path / "s.toml"
    with open(p, "wb") as f:
        f.truncate(2 * 2**30)  # 2 GiB of holes: nothing on disk, all of it to read
    t0 = time.monotonic()
    assert main(["check", str(p)]) == 2
    err = capsys.readouterr().err
    assert "2.05e+03 MiB" in err, err
    assert "the limit for a scenario file is 16 MiB" in err and err.count("\n") == 1
    assert time.monotonic() - t0 < 2.0


def test_a_directory_and_a_dangling_link_are_refused(tmp_path, capsys):
    assert main(["check", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    link = tmp_path / "gone.toml"
    link.symlink_to(tmp_path / "nowhere.toml")
    assert main(["check", str(link)]) == 2
    assert "no such file" in capsys.readouterr().err


def test_key_parts_are_counted_per_key_not_per_line():
    from mixflow.scenario.load import prescan

    inline = "regions = [" + ", ".join(f'{{name = "R{i}", a.b = 1, c.d.e = 2}}' for i in range(100)) + "]\n"
    assert prescan(inline, 64) is None  # 300 short keys on one line
    assert prescan("x = {" + ".".join("k" * 2 for _ in range(70)) + " = 1}\n", 64) == (1, 70)
    assert prescan("[a.b]\nc.d = [1.5, 2.5]\n", 3) is None


def test_a_generated_grid_with_its_regions_as_one_inline_array_is_accepted(tmp_path, capsys):
    d = generate("grid", 9, seed=0)
    text = tomli_w.dumps({k: v for k, v in d.items() if k != "regions"})
    inline = "regions = [" + ", ".join(_inline(r) for r in d["regions"]) + "]\n"
    p = tmp_path / "g.toml"
    p.write_text(inline + text)
    assert main(["check", str(p)]) == 0, capsys.readouterr().err


def _inline(table: dict) -> str:
    """One TOML inline table with its sub-tables as dotted keys (``trip_lengths_m.interior_interior = ...``)."""
    parts = []
    for k, v in table.items():
        if isinstance(v, dict):
            parts += [f"{k}.{k2} = {tomli_w.dumps({'x': v2}).split(' = ', 1)[1].strip()}" for k2, v2 in v.items()]
        else:
            parts.append(f"{k} = {tomli_w.dumps({'x': v}).split(' = ', 1)[1].strip()}")
    return "{" + ", ".join(parts) + "}"


def test_paper_scenario_file_still_loads():
    from mixflow.scenario import load_scenario

    assert load_scenario(PAPER).simulation.horizon_s > 0


# --------------------------------------------------------------------------- values that cannot make a finite run

PAPER_TEXT = PAPER.read_text()


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        (
            "\ncontrol_step_s = 60 ",
            "\ncontrol_step_s = 100000000000000000000000 ",
            ["simulation", "longer than horizon_s"],
        ),
        ("\ncontrol_step_s = 60 ", "\ncontrol_step_s = 1e300 ", ["simulation", "longer than horizon_s"]),
        ("\nlogit_mu_per_min = 0.5 ", "\nlogit_mu_per_s = 1e308 ", ["behaviour", "logit_mu_per_s", "overflow"]),
        ("\nlogit_mu_per_min = 0.5 ", "\nlogit_mu_per_min = 1e300 ", ["behaviour", "logit_mu_per_min"]),
        ("\nmax_accumulation_veh = 13000", "\nmax_accumulation_veh = 1e308", ["regions[0].max_accumulation_veh"]),
        (
            "\ninitial_accumulation_veh = ",
            "\ninitial_accumulation_veh = 1e306 #",
            ["regions[0].initial_accumulation_veh"],
        ),
        ("\njam_density_veh_km = 375", "\njam_density_veh_km = 1e308", ["expressways[0].mainline.jam_density_veh_km"]),
        ("\nfree_flow_speed_m_s = 9.0", "\nfree_flow_speed_m_s = 1e-320", ["regions[0].free_flow_speed_m_s"]),
        ("\ncell_length_m = 500", "\ncell_length_m = 1e308", ["expressways[0].cell_length_m"]),
        ('\nname = "E12"', '\nname = "E' + "1" * 300 + '"', ["expressways[0].name", "64 characters"]),
    ],
)
def test_values_that_cannot_make_a_finite_run_are_refused_naming_the_field(tmp_path, capsys, old, new, words):
    """Each got through ``check`` and then overflowed, failed in the route search with a message about routes,
    or (a 300-character name) hung laying out the figures; now ``check`` refuses it, naming the field."""
    assert old in PAPER_TEXT, old
    p = tmp_path / "s.toml"
    p.write_text(PAPER_TEXT.replace(old, new, 1))
    assert main(["check", str(p)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert lines and all(x.startswith(f"mixflow: {p}: ") for x in lines), err
    assert "no route" not in err and "Traceback" not in err
    for w in words:
        assert w in err, (w, err)


def test_a_non_finite_result_is_one_line_naming_the_key(tmp_path):
    from mixflow.errors import NonFiniteError
    from mixflow.io import write_json

    with pytest.raises(NonFiniteError, match=r"^s.json: mpc.solve_s\[2\] is inf, not a finite number"):
        write_json(tmp_path / "s.json", {"mpc": {"solve_s": [0.1, 0.2, float("inf")]}})
    assert not list(tmp_path.iterdir())


def test_a_long_silent_phase_prints_a_plain_line_every_interval():
    import io

    from mixflow.progress import Heartbeat, Progress

    out = io.StringIO()
    with Heartbeat("run ngnc", phase="simulating", stream=out, interval=0.2) as hb:
        time.sleep(0.5)
        hb.phase = "writing the time series"
        time.sleep(0.5)
    lines = out.getvalue().splitlines()
    assert lines and lines[0].startswith("run ngnc: simulating, ") and lines[0].endswith(" s")
    assert any(x.startswith("run ngnc: writing the time series, ") for x in lines), lines
    assert 3 <= len(lines) <= 6, lines
    quiet = io.StringIO()  # a progress line (or bar) shown meanwhile: no heartbeat on top of it
    with (
        Heartbeat("run cgc", stream=quiet, interval=0.4),
        Progress(100, "cgc", stream=io.StringIO(), interval=0.05) as p,
    ):
        for _ in range(10):
            p.update(1)
            time.sleep(0.1)
    assert quiet.getvalue() == ""


def test_many_warnings_of_a_kind_are_three_lines_and_a_count(tmp_path, capsys):
    """A row of 40 regions with demand between two of them: the trip lengths no route uses are not one line per
    region and key, but three lines and a count."""
    d = generate("row", 40, seed=0)
    d["demand"] = [x for x in d["demand"] if (x["origin"], x["destination"]) == ("R1", "R2")]
    for r in d["regions"]:
        r["initial_accumulation_veh"] = 0.0
    for e in d["expressways"]:
        e["initial_density_veh_km"] = 0.0
    p = tmp_path / "row.toml"
    p.write_text(tomli_w.dumps(d))
    assert main(["check", str(p)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    kind = [x for x in err if "given but no route with demand uses it" in x]
    assert len(kind) == 4, err
    assert kind[-1].startswith("mixflow: warning: ... and ") and "more like it" in kind[-1]
    n = int(kind[-1].split("... and ")[1].split(" more")[0].replace(",", ""))
    given = sum(1 for r in d["regions"] for v in r["trip_lengths_m"].values() if v is not None)
    assert given - 8 <= n + 3 <= given  # all but the few the one OD pair's routes use


@pytest.mark.parametrize("k", ["1000000", "401"])
def test_generate_bounds_k_before_it_starts(tmp_path, capsys, k):
    t0 = time.monotonic()
    assert main(["generate", "grid" if k != "401" else "row", k, "--out", str(tmp_path / "g.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "K must be at most 400" in err, err
    assert time.monotonic() - t0 < 2.0 and not (tmp_path / "g.toml").exists()


# --------------------------------------------------------------------------- memory, estimated before allocating


def test_the_size_estimate_holds_what_a_long_expressway_run_allocates(tmp_path):
    """30,000 cells, figures included: the process's peak memory stays within the estimate check makes (plus the
    interpreter and its libraries). The space-time figure used to hold every cell and step several times over
    (8.7 GB at 100,000 cells, against 1.9 GB for the run itself)."""

    from mixflow.limits import estimate
    from mixflow.model.topology import kept_routes
    from mixflow.scenario import load_scenario

    p = tmp_path / "long.toml"
    p.write_text(PAPER_TEXT.replace("\ncells = 17", "\ncells = 30000", 1))
    size = estimate(sc := load_scenario(p), kept_routes(sc))
    code = (
        "import resource, sys\nfrom mixflow.cli import main\nrc = main(sys.argv[1:])\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)\nsys.exit(rc)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, "run", str(p), "--out", str(tmp_path / "o"), "--no-progress"],
        capture_output=True, text=True, env=SUBPROCESS_ENV, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    peak = int(r.stdout.strip().splitlines()[-1])
    base = 600 * 2**20  # Python, numpy, numba, matplotlib and the compiled model, before any series
    assert size.run_bytes > 30000 * 1080 * 8  # the densities alone
    assert peak <= size.run_bytes + base, (peak / 2**20, size.run_bytes / 2**20)
    assert (tmp_path / "o" / "density.png").stat().st_size > 0


def test_memory_is_the_control_groups_where_that_is_lower(monkeypatch, tmp_path):
    import mixflow.limits as lim

    f = tmp_path / "memory.max"
    f.write_text("1073741824\n")
    monkeypatch.setattr(lim, "CGROUP_MEMORY_FILES", (str(f),))
    assert lim.physical_memory_bytes() == 2.0**30
    f.write_text("max\n")
    assert lim.physical_memory_bytes() > 2.0**30  # no limit: the machine's


# --------------------------------------------------------------------------- faults of the machine and the network


def test_a_full_disk_is_one_line_and_the_earlier_run_stays(tmp_path, capsys, monkeypatch):
    import errno

    import mixflow.io

    out = tmp_path / "run"
    assert main(["run", str(PAPER), "--out", str(out), "--no-plots", "--no-progress"]) == 0
    before = (out / "summary.json").read_bytes()
    capsys.readouterr()
    real = mixflow.io.write_text

    def full(path, text):
        if str(path).endswith("manifest.json"):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))  # as io.atomic_path raises it
        real(path, text)

    monkeypatch.setattr(mixflow.io, "write_text", full)
    assert main(["run", str(PAPER), "--out", str(out), "--no-plots", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "manifest.json: cannot write: No space left on device" in err, err
    assert (out / "summary.json").read_bytes() == before  # the earlier run, as it was
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no staging folder, no lock left


def test_a_file_where_a_folder_should_be_is_one_line(tmp_path, capsys):
    (tmp_path / "rep").mkdir()
    (tmp_path / "rep" / "runs").write_text("not a folder")
    rc = main(["reproduce", "--quick", "--out", str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "runs" in err and "Not a directory" in err, err


def test_stale_staging_folders_of_dead_processes_are_removed(tmp_path, capsys):
    gone = subprocess.Popen(["true"])
    gone.wait()
    stale = tmp_path / f".other.staging-{gone.pid}-abc123"
    (stale / "big").mkdir(parents=True)
    alive = tmp_path / f".third.staging-{os.getpid()}-abc123"  # a living process's: left alone
    alive.mkdir()
    assert main(["run", str(PAPER), "--out", str(tmp_path / "run"), "--no-plots", "--no-progress"]) == 0
    assert not stale.exists() and alive.exists()


def test_an_unreachable_executor_is_one_line_within_seconds(tmp_path):
    pytest.importorskip("distributed")
    t0 = time.monotonic()
    for ex, words in (("tcp://127.0.0.1:1", ["nothing answers there"]), ("tcp://127.0.0.1:99999", ["1 to 65535"])):
        r = _cli("sweep", str(PAPER), "--policy", "ngnc", "--grid", "demand.scale=1", "--executor", ex,
                 "--out", str(tmp_path / "sw"))  # fmt: skip
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.strip().splitlines()[-1].startswith("mixflow: --executor") and words[0] in r.stderr
    assert time.monotonic() - t0 < 40


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_a_non_finite_grid_or_override_value_is_refused_at_once(tmp_path, capsys, value):
    assert main(["sweep", str(PAPER), "--policy", "ngnc", "--grid", f"demand.scale=1,{value}",
                 "--out", str(tmp_path / "sw")]) == 2  # fmt: skip
    assert f"--grid demand.scale: {value} is not a finite number" in capsys.readouterr().err
    assert not (tmp_path / "sw").exists()
    assert main(["check", str(PAPER), "--override", f"regions.0.xi={value}"]) == 2
    assert "is not a finite number" in capsys.readouterr().err


def test_reproduce_on_another_network_says_what_it_needs(capsys, tmp_path):
    from .conftest import CORRIDOR

    assert main(["reproduce", "--quick", "--scenario", str(CORRIDOR), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "which need its network" in err and "mixflow sweep" in err
    assert not (tmp_path / "r").exists()


def test_perimeter_gains_beyond_reason_are_refused(tmp_path, capsys):
    p = tmp_path / "g.toml"
    p.write_text(PAPER_TEXT.replace("gain_p_per_veh = 4e-4", "gain_p_per_veh = 1e308", 1).replace(
        "gain_i_per_veh = 4e-5", "gain_i_per_veh = 1e308", 1))  # fmt: skip
    assert main(["run", str(p), "--policy", "perimeter", "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "control.perimeter.gain_p_per_veh" in err and "Traceback" not in err, err


def test_an_atomic_write_that_fails_names_the_file_meant_and_leaves_nothing(tmp_path, monkeypatch):
    import errno

    from mixflow.io import write_text

    def no_space(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", no_space)
    with pytest.raises(OSError) as info:
        write_text(tmp_path / "summary.json", "{}")
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(tmp_path / "summary.json")
    assert list(tmp_path.iterdir()) == []
