"""Output folders and caches under faults: unwritable or full output locations found before any
work, staging files that cannot pass for outputs, debris of killed runs removed by the next run,
a helper server that dies with the CLI, one run per output folder at a time, sections published
as a whole set, the inspect cache refusing damaged entries, and run-folder names kept under
--runs."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import laspy
import numpy as np
import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from conftest import REPO
from tunnelclean.errors import (InputFileError, OutputBusyError, OutputExistsError,
                                OutputLocationError)
from tunnelclean.io import read, write
from tunnelclean_cli import app
from tunnelclean_schemas.denoise import DenoiseParams
from tunnelclean_schemas.sections import SectionsParams


def _gone(pid: int) -> bool:
    """Whether a process has exited (a zombie nobody reaped counts as exited)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.fixture
def read_only(tmp_path):
    """Make folders unwritable: chmod for a user, the immutable flag for root (which ignores
    permissions); skipped where neither works."""
    made = []

    def make(path: Path) -> Path:
        path.mkdir(parents=True, exist_ok=True)
        if os.geteuid() != 0:
            os.chmod(path, 0o555)
        elif subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode != 0:
            pytest.skip("running as root where chattr +i is not available")
        made.append(path)
        return path

    yield make
    for p in made:
        if os.geteuid() != 0:
            os.chmod(p, 0o755)
        else:
            subprocess.run(["chattr", "-i", str(p)], capture_output=True)


@pytest.fixture
def tube(tube_cloud, tmp_path):
    return write(tmp_path / "t.laz", tube_cloud)


def _denoise(inp, out, **kw):
    from tunnelclean.denoise import denoise

    return denoise(DenoiseParams(input=inp, out=out, method="sor", **kw))


def _no_work(monkeypatch):
    """Fail the test if the run gets as far as loading its method or reading its cloud."""
    import tunnelclean.denoise.runners as run_mod
    import tunnelclean.section_tables as sec_mod

    def work(*a, **k):
        raise AssertionError("work started before the output location was checked")

    monkeypatch.setattr(run_mod, "get_method", work)
    monkeypatch.setattr(sec_mod, "read", work)


# -- item 6: the output location is checked before any work ---------------------------------

def test_unwritable_output_folder_is_refused_before_any_work(tube, tmp_path, read_only,
                                                              monkeypatch):
    ro = read_only(tmp_path / "ro")
    _no_work(monkeypatch)
    for out in (ro, ro / "o"):          # an existing folder, and a new one inside it
        with pytest.raises(OutputLocationError, match="not writable") as e:
            _denoise(tube, out)
        assert str(out) in str(e.value) and "choose another output folder" in str(e.value)
        with pytest.raises(OutputLocationError, match="not writable"):
            from tunnelclean.section_tables import run_sections

            run_sections(SectionsParams(input=tube, out=out))
    r = CliRunner().invoke(app, ["denoise", str(tube), "--out", str(ro), "--method", "sor"])
    assert r.exit_code == 2 and r.output.startswith("error: ") and "not writable" in r.output
    assert len(r.output.strip().splitlines()) == 1, r.output
    assert not list(ro.iterdir())


def test_output_disk_without_room_is_refused_before_any_work(tube, tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 1000, 1000))
    with pytest.raises(OutputLocationError, match="MB free on its disk") as e:
        DenoiseParams(input=tube, out=tmp_path / "o", method="sor")
    assert str(tmp_path / "o") in str(e.value)
    r = CliRunner().invoke(app, ["denoise", str(tube), "--out", str(tmp_path / "o"),
                                 "--method", "sor"])
    assert r.exit_code == 2 and "free some space" in r.output
    assert not (tmp_path / "o").exists()


# -- item 9: staging files, stale staging folders, the CLI's server -------------------------

def test_outputs_being_written_do_not_bear_output_names(tube, tmp_path):
    from tunnelclean.denoise.outputs import OutputSet, output_names
    from tunnelclean.io import READ_FORMATS
    from tunnelclean.io.las import read_header

    cloud = read(tube)
    stage = tmp_path / "stage"
    stage.mkdir()
    outs = OutputSet(stage, tube, read_header(tube))
    n = len(cloud)
    keep = np.arange(n) % 3 > 0
    outs.write_chunk(cloud, np.where(keep, 64, 7), keep, np.where(keep, 0.1, 0.9))
    names = set(output_names(tube).values())
    during = sorted(p.name for p in stage.iterdir())
    assert during and not names & set(during), during      # a killed run leaves no LAZ name
    assert not [n for n in during if Path(n).suffix in READ_FORMATS], during   # nor any cloud
    outs.close()
    assert sorted(p.name for p in stage.iterdir()) == sorted(names)
    clean = laspy.read(stage / output_names(tube)["clean"])
    assert clean.header.point_count == keep.sum() and clean.header.are_points_compressed


def test_next_run_removes_staging_folders_of_dead_runs(tube, tmp_path):
    out = tmp_path / "o"
    stale = tmp_path / f".o.partial-{_dead_pid()}"
    (stale / ".tiles-x").mkdir(parents=True)
    (stale / "t.labelled.laz").write_bytes(b"LASF")
    other = tmp_path / ".other.partial-1"       # another folder's staging: not ours to touch
    other.mkdir()
    s = _denoise(tube, out)
    assert not stale.exists() and other.exists()
    assert sorted(p.name for p in out.iterdir()) == sorted([*s["outputs"].values(), "summary.json"])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([".other.partial-1", "o", "t.laz"])


_TIED_CHILD = """
import sys, time
from tunnelclean_flows.server import spawn_tied
p = spawn_tied([sys.executable, "-c", "import time; time.sleep(120)"])
print(p.pid, flush=True)
time.sleep(120)
"""


def test_a_helper_the_cli_starts_dies_with_it():
    """The CLI's Prefect server is started by spawn_tied: kill -9 of the CLI takes it down."""
    if not sys.platform.startswith("linux"):
        pytest.skip("the parent-death signal is Linux only")
    cli = subprocess.Popen([sys.executable, "-c", _TIED_CHILD], cwd=REPO, stdout=subprocess.PIPE,
                           text=True)
    try:
        helper = int(cli.stdout.readline())
        assert not _gone(helper)
        cli.kill()
        cli.wait()
        deadline = time.time() + 10
        while not _gone(helper) and time.time() < deadline:
            time.sleep(0.05)
        assert _gone(helper), "the helper outlived the process that started it"
    finally:
        cli.kill()


def _descendants(pid: int) -> list[int]:
    kids = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        kids.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for k in kids.get(todo.pop(), []):
            out.append(k)
            todo.append(k)
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@pytest.mark.slow
def test_killed_prefect_cli_run_leaves_no_server(tube, tmp_path):
    """kill -9 of ``tunnelclean denoise --engine prefect`` once its server is up: no Prefect
    server (nor any other process of the run) survives it."""
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    cli = subprocess.Popen([sys.executable, "-m", "tunnelclean_cli", "denoise", str(tube),
                            "--out", str(tmp_path / "o"), "--method", "sor", "--engine", "prefect",
                            "--workers", "1"], cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    servers = []
    while time.time() < deadline and not servers and cli.poll() is None:
        servers = [p for p in _descendants(cli.pid) if "server start" in _cmdline(p)
                   or "uvicorn" in _cmdline(p)]
        time.sleep(0.2)
    assert servers, "the run started no server"
    time.sleep(3)
    family = _descendants(cli.pid)
    cli.kill()
    cli.wait()
    deadline = time.time() + 30
    while time.time() < deadline and not all(_gone(p) for p in family):
        time.sleep(0.2)
    left = [(p, _cmdline(p)) for p in family if not _gone(p)]
    for p, _ in left:
        os.kill(p, signal.SIGKILL)
    assert not left


# -- item 10: one run per output folder ------------------------------------------------------

def test_second_run_into_a_busy_output_folder_fails_clearly(tube, tube_cloud, tmp_path):
    from tunnelclean.denoise.outputs import prepare_out_dir, publish

    out = tmp_path / "o"
    other = write(tmp_path / "u.laz", tube_cloud)
    first = prepare_out_dir(out, False)          # run 1 is under way
    with pytest.raises(OutputBusyError) as e:
        _denoise(other, out)                     # run 2, into the same empty folder
    msg = str(e.value)
    assert str(out) in msg and f"pid {os.getpid()}" in msg and "choose another output folder" in msg
    assert not out.exists()
    (first / "t.labelled.laz").write_text("run 1")
    publish(first, out)
    assert [p.name for p in out.iterdir()] == ["t.labelled.laz"]
    assert not (tmp_path / ".o.lock").exists()
    s = _denoise(other, tmp_path / "o2")                         # the lock was released
    assert s["points"] == len(tube_cloud)


_HOLDER = """
import sys, time
from tunnelclean.denoise.outputs import prepare_out_dir
stage = prepare_out_dir(sys.argv[1], False)
(stage / "t.labelled.laz.partial").write_bytes(b"LASF")
print("ready", flush=True)
time.sleep(120)
"""


def test_a_killed_run_releases_its_folder_and_the_next_run_cleans_up(tube, tmp_path):
    out = tmp_path / "o"
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(out)], cwd=REPO,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "ready"
        with pytest.raises(OutputBusyError, match=f"pid {holder.pid}"):
            _denoise(tube, out)
    finally:
        holder.kill()
        holder.wait()
    assert (tmp_path / f".o.partial-{holder.pid}").exists()
    s = _denoise(tube, out)
    assert s["points"] > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o", "t.laz"]


# -- item 11: overwrite replaces the whole set, all at once ------------------------------------

def test_denoise_overwrite_with_another_input_replaces_the_previous_outputs(tube, tube_cloud,
                                                                           tmp_path):
    out = tmp_path / "o"
    a = _denoise(tube, out)
    (out / "notes.txt").write_text("mine")
    other = write(tmp_path / "u.ply", tube_cloud)
    b = _denoise(other, out, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [*b["outputs"].values(), "summary.json", "notes.txt"])
    assert not set(a["outputs"].values()) & {p.name for p in out.iterdir()}


@pytest.fixture
def sections_scene(tube_cloud, tmp_path):
    inp = write(tmp_path / "t.laz", tube_cloud)
    return inp, tmp_path / "s"


def _sections(inp, out, **kw):
    from tunnelclean.section_tables import run_sections

    return run_sections(SectionsParams(input=inp, out=out, spacing=2.0, **kw))


def test_sections_overwrite_replaces_the_previous_set(sections_scene):
    inp, out = sections_scene
    _sections(inp, out, compare_with=inp)
    assert (out / "table3.parquet").exists() and (out / "table3.md").exists()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputExistsError, match="--overwrite"):
        _sections(inp, out)
    b = _sections(inp, out, overwrite=True, plots=False)
    import pyarrow.parquet as pq

    assert sorted(p.name for p in out.iterdir()) == ["centreline.json", "deviation.parquet",
                                                     "notes.txt", "sections.parquet"]
    assert set(pq.read_table(out / "sections.parquet").to_pandas().run_id) == {b["run_id"]}


def test_interrupted_sections_overwrite_keeps_the_previous_set_whole(sections_scene, monkeypatch):
    inp, out = sections_scene
    _sections(inp, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    import tunnelclean.report.plots as plots

    def killed(*a, **k):
        raise KeyboardInterrupt("killed while plotting")

    monkeypatch.setattr(plots, "plot_profile_along", killed)
    with pytest.raises(KeyboardInterrupt):
        _sections(inp, out, overwrite=True, thickness=0.2)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in out.parent.iterdir()) == ["s", "t.laz"]


def test_failed_sections_run_leaves_no_folder(sections_scene, tmp_path):
    inp, _ = sections_scene
    out = tmp_path / "new" / "deep" / "s"
    with pytest.raises(InputFileError, match="classification"):
        _sections(inp, out, compare_with=inp, compare_lining_only=True)
    assert not (tmp_path / "new").exists()


# -- item 4: the inspect cache reuses only intact entries ---------------------------------------

def _built(root: Path, payload: bytes = b"x" * 1000) -> Path:
    from tunnelclean_tasks.cached_stages import _Building

    b = _Building(str(root / "outputs" / "outputs-abc"))
    with b as d:
        (d / "t.clean.laz").write_bytes(payload)
        (d / "sub").mkdir()
        (d / "sub" / "part.npy").write_bytes(b"y" * 10)
    return b.final


def _force_writable(path: Path) -> None:
    """A user who insists on editing a run's read-only output in place (root needs not)."""
    if os.geteuid() != 0:
        with pytest.raises(PermissionError):
            open(path, "r+b")
        os.chmod(path, 0o644)


def test_damaged_cache_entry_is_not_reused(tmp_path):
    from tunnelclean.inspection import place as _place
    from tunnelclean_flows.pipeline import stage
    from tunnelclean_tasks.cached_stages import is_built

    entry = _built(tmp_path)
    assert is_built(entry) and not stage("outputs", [], str(entry)).refresh_cache
    run = tmp_path / "run"
    _place(entry / "t.clean.laz", run / "t.clean.laz")
    placed = run / "t.clean.laz"
    # the run's own file (a reflink or a copy): no inode shared with the cache or another run
    assert not os.path.samefile(placed, entry / "t.clean.laz")
    assert placed.read_bytes() == (entry / "t.clean.laz").read_bytes()
    with open(placed, "r+b") as f:                           # an edit of the run's file
        f.seek(10)
        f.write(b"EDITED")
    assert is_built(entry)                                   # changes nothing in the cache
    os.utime(entry / "t.clean.laz", ns=(0, 12345))           # a new time, the same bytes
    assert is_built(entry)
    cached = entry / "t.clean.laz"
    _force_writable(cached)
    with open(cached, "r+b") as f:                           # an edit of the cache itself
        f.seek(10)
        f.write(b"EDITED")
    assert not is_built(entry)
    assert stage("outputs", [], str(entry)).refresh_cache    # the flow recomputes it
    from tunnelclean_tasks.cached_stages import damage

    assert damage(entry) == "t.clean.laz was modified"
    entry = _built(tmp_path / "2")
    (entry / "sub" / "part.npy").write_bytes(b"y" * 11)
    assert "changed size" in damage(entry)
    (entry / "sub" / "part.npy").unlink()
    assert damage(entry) == "sub/part.npy is gone"
    (entry / ".complete").write_text("")                     # the old format: no file record
    assert not is_built(entry)


def test_building_folders_of_dead_processes_are_removed(tmp_path):
    import socket

    from tunnelclean_tasks.cached_stages import _Building

    b = _Building(str(tmp_path / "tile" / "tile-abc"))
    host = "".join(c if c.isalnum() or c in "_-" else "_" for c in socket.gethostname())
    dead = tmp_path / "tile" / f".tile-abc.tmp-{host}-{_dead_pid()}-0123abcd"
    alive = tmp_path / "tile" / f".tile-abc.tmp-{host}-{os.getpid()}-0123abcd"
    foreign = tmp_path / "tile" / f".tile-abc.tmp-otherhost-{_dead_pid()}-0123abcd"
    for d in (dead, alive, foreign):
        d.mkdir(parents=True)
    with b as d:
        (d / "f").write_text("1")
    assert not dead.exists() and alive.exists() and foreign.exists()


@pytest.mark.slow
@pytest.mark.server
def test_edited_run_output_does_not_reach_later_runs(small_tunnel, tiny_model, tmp_path,
                                                     prefect_server):
    from tunnelclean_flows.inspection import run_inspect
    from tunnelclean_schemas.inspect import InspectParams

    def inspect(**kw):
        return run_inspect(InspectParams(input=small_tunnel, tunnel="t1", epoch="2026-01",
                                         runs=tmp_path / "runs", model=str(tiny_model),
                                         tile_length=8.0, workers=1, **kw))

    a = inspect()
    clean = next(Path(a["run_dir"]).glob("*.clean.laz"))
    pristine = clean.read_bytes()
    _force_writable(clean)
    with open(clean, "r+b") as f:                            # an edit in place
        f.seek(len(pristine) // 2)
        f.write(b"\0" * 64)
    b = inspect(section_spacing=0.5)
    assert next(Path(b["run_dir"]).glob("*.clean.laz")).read_bytes() == pristine


# -- item 12: names under --runs ---------------------------------------------------------------

BAD_NAMES = ["..", ".", "../../etc", "a/b", "a\\b", ".cache", "-x", "", "a" * 101, "x."]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_tunnel_and_epoch_names_cannot_leave_runs(tmp_path, name):
    from tunnelclean_schemas.inspect import InspectParams, WatchParams

    for kw in ({"tunnel": name}, {"epoch": name}):
        with pytest.raises(ValidationError, match="cannot name a folder under runs/"):
            InspectParams(input=tmp_path / "a.laz", runs=tmp_path / "runs", **kw)
    with pytest.raises(ValidationError, match="cannot name a folder under runs/"):
        WatchParams(inbox=tmp_path, tunnel=name)
    assert InspectParams(input=tmp_path / "a.laz", tunnel="metro-line_2.v3", epoch="2026-03")


def test_inspect_cli_and_the_event_deployment_refuse_unsafe_names(tube, tmp_path):
    import yaml

    from tunnelclean_schemas.inspect import InspectParams

    runs = tmp_path / "runs"
    for opt in ("--tunnel", "--epoch"):
        r = CliRunner().invoke(app, ["inspect", str(tube), opt, "../../escape", "--runs", str(runs)])
        assert r.exit_code == 2 and "cannot name a folder under runs/" in r.output, r.output
        assert len(r.output.strip().splitlines()) == 1
    assert not runs.exists() and not (tmp_path.parent / "escape").exists()
    # the inspect-on-arrival deployment takes the tunnel from the event: the same model refuses it
    dep = next(d for d in yaml.safe_load((REPO / "prefect.yaml").read_text())["deployments"]
               if d["name"] == "inspect-on-arrival")
    params = dict(dep["triggers"][0]["parameters"]["params"])
    event = {"tunnelclean.path": str(tube), "tunnelclean.tunnel": "../../etc"}
    for k, v in params.items():
        if isinstance(v, str) and v.startswith("{{"):
            params[k] = event[v.split("'")[1]]
    assert params["tunnel"] == "../../etc"
    with pytest.raises(ValidationError, match="tunnel"):
        InspectParams.model_validate(params)


def test_an_output_folder_that_holds_the_input_is_refused(tube, tmp_path):
    """``denoise DIR/X.labelled.laz --out DIR --overwrite`` deleted its own input."""
    import shutil

    d = tmp_path / "out"
    d.mkdir()
    inp = Path(shutil.copy(tube, d / "x.labelled.laz"))
    for out in (d, tmp_path):
        r = CliRunner().invoke(app, ["denoise", str(inp), "--out", str(out), "--overwrite"])
        assert r.exit_code == 2 and "holds the input" in r.output, r.output
    assert inp.exists() and inp.stat().st_size > 0


def test_report_markdown_keeps_paths_with_backticks_inside_their_code_span():
    """report.md and the Prefect Markdown artifact: a file name with backticks must not end its
    code span and let raw HTML through."""
    import re

    from tunnelclean.report.markdown import code

    name = "scan`<img src=x onerror=alert(1)>``.laz"
    span = code(name)
    fence = re.match(r"`+", span).group(0)
    assert span.endswith(fence) and len(fence) == 3           # longer than any run inside
    inner = span[len(fence):-len(fence)]
    assert inner.strip() == name and fence not in inner
    assert code("a`b\nc") == "``a`b c``"                      # one line, one span
