"""The whole generalisation bench (docs/generalisation.md, groups 1-7) as one command, written row by row to JSON.

    .venv/bin/python bench/generalisation.py --groups 1 2 4 5 --label NAME --out DIR [--resume] [--only TEXT] [--rematch]
    .venv/bin/python bench/generalisation.py --compare BEFORE.json AFTER.json     (one markdown table per group)
    .venv/bin/python bench/generalisation.py --table NAME.json

Groups (each run is a child process of the measured code, one at a time, ``--jobs 1`` where it is an option):
1. the shared real sets through ``omnisfm reconstruct FOLDER --no-lines --jobs 1 --no-cache [--seed S]`` on fresh
   copies in a temporary folder (natural name order, or a project made in a given order), some run again on the
   project they saved; fisheye2's camera against OCamCalib (``bench.reconstruct_folder.theta_errors`` to 0.85
   r_max, and over ``bench.lens_zoo.compared_pixels`` within 250 px of OCamCalib's centre), the rotation of every
   pair of images against the checkerboard's (``bench.reconstruct_folder.board_errors``);
2. the 10 fisheye2 pairs, ``bench/autocal.py --real-only`` and the same pairs through ``omnisfm autocalibrate``;
3. the turntable, ``bench/turntable.py``;
4. the lens zoo at 480 px, 8 views, the product path, ``bench/lens_zoo.py --reconstruct CASE`` (one case per
   process), and its two-view table ``--pairs CASE``;
5. the synthetic mirror and fish-eye rows of ``bench/autocal.py --quick --no-real``;
6. the lens zoo at 960 px (as 4, without the pairs);
7. ``bench/walk_scaling.py --views 50 --jobs 1``.

Every run records the commit of the code it ran (the newest commit that changed anything but this bench: this
file, its test, docs/ and README.md; "+dirty" when that has uncommitted changes), the command, the CPU seconds of the child
(user + sys, ``resource.getrusage(RUSAGE_CHILDREN)``) and the load average at its end. The JSON is rewritten
atomically after every run, so an interrupted bench keeps what it did; ``--resume`` skips the runs already there.
The driver itself imports no project code: the evaluations run as children of the measured code
(``PYTHONPATH`` = ``--repo``), so one copy of this file can measure any worktree.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("OMNISFM_SHARED", "/work/shared")) / "data" / "omni"
FISHEYE2 = SHARED / "ocamcalib_fisheye2"
#: the pairs of ``bench/autocal.py --real-only`` (its ISSUE_PAIRS), in its order
FISHEYE2_PAIRS = ("7-15", "5-11", "3-9", "3-4", "8-15", "6-15", "4-9", "11-13", "2-3", "1-5")
#: the zoo's cases (core/synthetic/lens_zoo.py), in docs/generalisation.md's order
ZOO_CASES = ("circle inside", "clipped top/bottom, carpet at the rim", "clipped on four sides", "full-frame diagonal",
             "elliptical para-catadioptric", "hyperbolic mirror, own reflection")
#: cells that measure the machine, not the code: never a change in --compare
MACHINE_CELLS = ("commit", "CPU s (load)", "cpu s", "wall s", "s")
GROUP_TITLES = {
    1: "The shared real sets through `omnisfm reconstruct`",
    2: "The fisheye2 pairs, two views",
    3: "The turntable (`bench/turntable.py`)",
    4: "The lens zoo at 480 px, many views (product path) and its pairs",
    5: "The synthetic mirror and fish-eye rows of `bench/autocal.py --quick --no-real`",
    6: "The lens zoo at 960 px, many views (product path)",
    7: "The walk, `bench/walk_scaling.py --views 50 --jobs 1`",
}


# ----------------------------------------------------------------------------------------------- the runs


@dataclass
class Run:
    """One child process of the bench: its key (stable between commits), group, table, the command (argv after
    the interpreter, relative to the repository) and the parser of its output into rows of cells."""

    key: str
    group: int
    table: str
    argv: list[str]
    rows: Callable[["Run", subprocess.CompletedProcess, dict], list[dict]]
    shown: str = ""                          # the command as a user types it
    prepare: Callable[["Run", dict], None] | None = None
    extra: dict = field(default_factory=dict)


def _markdown_rows(text: str) -> list[dict]:
    """The rows of every markdown table in ``text`` as {header cell: cell}."""
    out, header = [], None
    for line in text.splitlines():
        if not line.startswith("|"):
            header = None
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if header is None:
            header = cells
        elif not all(set(c) <= set("-: ") for c in cells):
            out.append(dict(zip(header, cells)))
    return out


def _zoo_rows(run: Run, done: subprocess.CompletedProcess, ctx: dict) -> list[dict]:
    rows = []
    for cells in _markdown_rows(done.stdout):
        cells.pop("s", None)
        label = cells.pop("case", run.key)
        if "pair" in cells:
            label = f"{label}, {cells.pop('pair')}"
        rows.append({"label": label, "cells": cells})
    return rows or [_failed_row(run, done)]


def _failed_row(run: Run, done: subprocess.CompletedProcess) -> dict:
    tail = (done.stderr or "").strip().splitlines()[-1:] or ["no output"]
    return {"label": run.key, "cells": {"failed": f"exit {done.returncode}: {tail[0][:200]}"}}


_SYNTHETIC = re.compile(r"^(?P<lens>\S+(?: [\d.]+)?)\s+(?P<motion>sideways|forward|general)\s+(?P<fov>\d+)\s+"
                        r"(?P<out>[\d.]+)\s+(?P<seed>\d+)\s+(?P<rest>.*)$")
_SYNTHETIC_COLUMNS = ("model", "θ err°", "rot err°", "t err°", "F1", "RMS px", "wall s", "cpu s", "θ std at worst",
                     "θ std max", "t to axis°", "motion warning", "rival warning")


def _synthetic_rows(run: Run, done: subprocess.CompletedProcess, ctx: dict) -> list[dict]:
    """The case lines of bench/autocal.py's synthetic table (its print format in run_synthetic)."""
    rows = []
    for line in done.stdout.splitlines():
        m = _SYNTHETIC.match(line)
        if not m:
            continue
        label = f"{m['lens']} {m['motion']} {m['fov']}°, {float(m['out']):.0%} outliers, seed {m['seed']}"
        rest = m["rest"]
        if rest.startswith("FAILED"):
            rows.append({"label": label, "cells": {"model": rest}})
            continue
        tokens = rest.split()
        cells = dict(zip(_SYNTHETIC_COLUMNS, tokens[:len(_SYNTHETIC_COLUMNS)]))
        cells["goals"] = "NOT met" if rest.endswith("NOT met") else "met"
        floors = rest.split(None, len(_SYNTHETIC_COLUMNS))[-1].rsplit("NOT met" if cells["goals"] != "met" else "met", 1)[0]
        cells["floor θ / rot (free/fov)"] = " ".join(floors.split())
        rows.append({"label": label, "cells": cells})
    summary = [l.strip() for l in done.stdout.splitlines() if l.startswith(("degenerate-motion", "rival-fit"))]
    if summary:
        rows.append({"label": f"{run.key}: summary", "cells": {"model": "; ".join(summary)}})
    return rows or [_failed_row(run, done)]


_REAL_PAIR = re.compile(r"^\s*(?P<pair>\d+-\d+)\s+(?P<seed>\d+)\s+(?P<sift>\d+)\s+(?P<guided>\S+)\s+(?P<inl>\d+)\s+"
                        r"(?P<model>.+?)\s+(?P<rms>[\d.]+)\s+(?P<med>[\d.]+)\s+(?P<max>[\d.]+)\s+(?P<board>\S+)\s+"
                        r"(?P<std>\S+)\s+(?P<z>\S+)\s+(?P<wall>[\d.]+)\s+(?P<goals>met|NOT met)$")


def _real_pair_rows(run: Run, done: subprocess.CompletedProcess, ctx: dict) -> list[dict]:
    """The pair lines of bench/autocal.py's real table (its print format in run_real)."""
    rows = []
    for line in done.stdout.splitlines():
        m = _REAL_PAIR.match(line)
        if m:
            rows.append({"label": m["pair"], "cells": {
                "SIFT, guided, inliers": f"{m['sift']}, {m['guided']}, {m['inl']}", "model": m["model"],
                "RMS px": m["rms"], "θ err median / max": f"{m['med']} / {m['max']}", "max ≤ board": m["board"],
                "θ std": m["std"], "z med": m["z"], "all three goals": m["goals"]}})
        elif re.match(r"^\s*\d+-\d+\s+\d+\s+FAILED", line):
            pair = line.split()[0]
            rows.append({"label": pair, "cells": {"model": line.split("FAILED", 1)[1].strip(": ")[:200]}})
    return rows or [_failed_row(run, done)]


def _turntable_rows(run: Run, done: subprocess.CompletedProcess, ctx: dict) -> list[dict]:
    """bench/turntable.py's printed gaps, θ error, camera and goal."""
    text = done.stdout
    gap = {}
    for name in ("pairwise", "averaged", "bundle"):
        m = re.search(rf"^{name}\s+([\d.]+%)\s+([\d.]+)\s+([\d.]+°)", text, re.M)
        gap[name] = m.groups() if m else ("–", "–", "–")
    theta = re.search(r"theta\(r\) error \(r <= 0.95 r_max\): ([\d.]+) deg", text)
    rec = re.search(r"camera (\S+) \{'f': (?:np\.float64\()?([\d.]+).*RMS ([\d.]+) px, (\d+) points", text)
    goal = re.search(r"goal .*: (met|NOT met)", text)
    if not (theta and rec):
        return [_failed_row(run, done)]
    return [{"label": "36 views, 183° fish-eye", "cells": {
        "pairwise chaining gap": gap["pairwise"][0], "averaged": gap["averaged"][0],
        "after the global adjustment (goal ≤ 0.5 %)":
            f"{gap['bundle'][0]} ({gap['bundle'][1]} mm, {gap['bundle'][2]}) {goal[1] if goal else '–'}",
        "θ(r) err ≤ 0.95 r_max": f"{theta[1]}°", "RMS px, points": f"{rec[3]}, {rec[4]}",
        "model, f px": f"{rec[1]}, {rec[2]}"}}]


def _walk_rows(run: Run, done: subprocess.CompletedProcess, ctx: dict) -> list[dict]:
    rows = []
    for line in done.stdout.splitlines():
        if line.startswith("{"):
            row = json.loads(line)
            cells = {"registered": str(row.get("registered", "–")),
                     "rotation err max°": f"{row.get('rotation_deg', {}).get('max', float('nan')):.3f}",
                     "θ err max°": f"{row.get('theta_deg', {}).get('max', float('nan')):.3f}",
                     "stage CPU s (the bench's)": f"{sum(row.get('cpu_seconds', {}).values()):.1f}"}
            if "error" in row:
                cells["error"] = row["error"]
            rows.append({"label": f"{row.get('views')} views", "cells": cells})
    return rows or [_failed_row(run, done)]


# group 1: omnisfm reconstruct on the shared real sets


def _render_zoo(run: Run, ctx: dict) -> None:
    """The case's 8 views rendered into bench/lens_zoo.py's cache before the run, so that its CPU seconds are the
    reconstruction's whether or not the images were cached."""
    _child_json(ctx, ["--render-zoo", run.extra["case"], str(run.extra["width"])])


def _copy_images(run: Run, ctx: dict) -> None:
    """A fresh folder of the set's images (natural name order), or, with ``order``, a project of them in that
    order made as a file dialog returns them (app's new_project + save_project, in a child of the measured code)."""
    folder = Path(run.extra["folder"])
    if run.extra.get("again"):
        if not (folder / "project.json").is_file():
            raise RuntimeError(f"{folder} has no saved project: the first run of this set is not in this session")
        return
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    names = run.extra["images"]
    for name in names:
        shutil.copy(Path(run.extra["source"]) / name, folder / name)
    if run.extra.get("ordered"):
        _child_json(ctx, ["--make-project", str(folder), *names])


def _reconstruct_rows(run: Run, done: subprocess.CompletedProcess, ctx: dict) -> list[dict]:
    cells = {"exit": str(done.returncode)}
    cells.update(_child_json(ctx, ["--evaluate-project", run.extra["folder"], run.extra["result"],
                                   "fisheye2" if run.extra["source"] == str(FISHEYE2) else "-"]))
    if done.returncode != 0 and "verdict" not in cells:
        tail = (done.stderr or "").strip().splitlines()[-1:] or [""]
        cells["verdict"] = f"failed: {tail[0][:300]}"
    return [{"label": run.extra["label"], "cells": cells}]


def _autocalibrate_rows(run: Run, done: subprocess.CompletedProcess, ctx: dict) -> list[dict]:
    cells = {"exit": str(done.returncode)}
    if Path(run.extra["result"]).is_file():
        cells.update(_child_json(ctx, ["--evaluate-pair", run.extra["result"]]))
    else:
        tail = (done.stderr or "").strip().splitlines()[-1:] or [""]
        cells["verdict"] = f"failed: {tail[0][:300]}"
    return [{"label": run.extra["pair"], "cells": cells}]


def runs_of(groups: list[int], work: Path, rematch: bool = False) -> list[Run]:
    """Every run of the groups asked for, in the order they are run; ``rematch``: the reconstructions of groups 1,
    4 and 6 with ``--rematch`` (the same keys, so that ``--compare`` puts them beside the runs without)."""
    also = ["--rematch"] if rematch else []
    runs: list[Run] = []
    fisheye2 = [f"Fisheye2_{k}.jpg" for k in range(1, 16)]
    for g in groups:
        if g == 1:
            sets = [("fisheye2 15", FISHEYE2, fisheye2, (0, 1, 2), (0,), False),
                    ("fisheye2 6, 13, 14, 15", FISHEYE2, [f"Fisheye2_{k}.jpg" for k in (6, 13, 14, 15)], (0, 1), (0,),
                     False),
                    ("fisheye2 6, 7, 8, 15 (the tests' four)", FISHEYE2,
                     [f"Fisheye2_{k}.jpg" for k in (6, 7, 8, 15)], (0, 1), (), False),
                    ("fisheye2 name order 13, 14, 15, 6", FISHEYE2, [f"Fisheye2_{k}.jpg" for k in (13, 14, 15, 6)],
                     (0, 1), (), True)]
            for name, source in (("fisheye190 (static camera, moving board)", SHARED / "ocamcalib_fisheye190"),
                                 ("Kaidan (static camera)", SHARED / "ocamcalib_kaidan_catadioptric"),
                                 ("omnidir (rotation only)", SHARED / "omnidir_catadioptric")):
                images = sorted(p.name for p in source.glob("*.jpg"))
                sets.append((f"{name.split(' (')[0]}, {len(images)} {name[len(name.split(' (')[0]):].strip()}",
                             source, images, (0,), (), False))
            for name, source, images, seeds, again, ordered in sets:
                for seed in seeds:
                    for second in (False, True) if seed in again else (False,):
                        tag = re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_") + f"_s{seed}"
                        folder = work / tag
                        result = folder.parent / f"{tag}{'_again' if second else ''}.json"
                        label = f"{name}, seed {seed}" + (", again (the saved project)" if second else "")
                        args = ["-m", "app.cli", "reconstruct", str(folder), "--no-lines", "--jobs", "1", "--no-cache",
                                "--seed", str(seed), "--out", str(result), *also]
                        runs.append(Run(f"g1/{tag}{'/again' if second else ''}", 1, "reconstruct", args,
                                        _reconstruct_rows, "omnisfm " + " ".join(args[2:]), _copy_images,
                                        {"folder": str(folder), "result": str(result), "images": images,
                                         "source": str(source), "ordered": ordered, "again": second, "label": label}))
        elif g == 2:
            runs.append(Run("g2/autocal_real", 2, "autocal_real", ["bench/autocal.py", "--real-only"],
                            _real_pair_rows))
            for pair in FISHEYE2_PAIRS:
                a, b = pair.split("-")
                result = work / f"autocalibrate_{pair}.json"
                args = ["-m", "app.cli", "autocalibrate", str(FISHEYE2 / f"Fisheye2_{a}.jpg"),
                        str(FISHEYE2 / f"Fisheye2_{b}.jpg"), "--out", str(result)]
                runs.append(Run(f"g2/autocalibrate/{pair}", 2, "autocalibrate", args, _autocalibrate_rows,
                                "omnisfm " + " ".join(args[2:]), None, {"pair": pair, "result": str(result)}))
        elif g == 3:
            runs.append(Run("g3/turntable", 3, "turntable",
                            ["bench/turntable.py", "--png", str(work / "turntable.png")], _turntable_rows))
        elif g in (4, 6):
            width = 480 if g == 4 else 960
            for case in ZOO_CASES:
                runs.append(Run(f"g{g}/zoo{width}/{case}", g, f"zoo{width}",
                                ["bench/lens_zoo.py", "--widths", str(width), "--views", "8", "--variants", "product",
                                 "--reconstruct", case, *also], _zoo_rows, prepare=_render_zoo,
                                extra={"case": case, "width": width}))
            if g == 4:
                for case in ZOO_CASES:
                    runs.append(Run(f"g4/zoo480_pairs/{case}", 4, "zoo480_pairs",
                                    ["bench/lens_zoo.py", "--widths", "480", "--views", "8", "--pairs", case],
                                    _zoo_rows, prepare=_render_zoo, extra={"case": case, "width": 480}))
        elif g == 5:
            for what in ("mirrors", "fisheyes"):
                runs.append(Run(f"g5/{what}", 5, "synthetic",
                                ["bench/autocal.py", f"--{what}-only", "--quick", "--no-real"], _synthetic_rows))
        elif g == 7:
            runs.append(Run("g7/walk50", 7, "walk", ["bench/walk_scaling.py", "--views", "50", "--jobs", "1"],
                            _walk_rows))
        else:
            raise SystemExit(f"no group {g}: the groups are 1-7")
    for run in runs:
        run.shown = run.shown or ".venv/bin/python " + " ".join(
            a if re.fullmatch(r"[\w./=-]+", a) else repr(a) for a in run.argv)
    return runs


# ----------------------------------------------------------------------------------------------- running


def code_commit(repo: Path) -> str:
    """The newest commit that changed anything but this bench (this file, its test, docs/, README.md): the code
    measured; "+dirty" when it has uncommitted changes."""
    paths = [".", f":(exclude)bench/{Path(__file__).name}", ":(exclude)tests/test_bench_generalisation.py",
             ":(exclude)docs", ":(exclude)README.md"]
    git = ["git", "-C", str(repo)]
    commit = subprocess.run(git + ["log", "-1", "--format=%h", "HEAD", "--", *paths], capture_output=True,
                            text=True, check=True).stdout.strip()
    dirty = subprocess.run(git + ["status", "--porcelain", "--untracked-files=no", "--", *paths],
                           capture_output=True, text=True, check=True).stdout.strip()
    return commit + ("+dirty" if dirty else "")


def _child_env(ctx: dict) -> dict:
    return dict(os.environ, PYTHONPATH=str(ctx["repo"]), QT_QPA_PLATFORM="offscreen", OMNISFM_SHARED=str(SHARED.parents[1]))


def _child_json(ctx: dict, args: list[str]) -> dict:
    """Run this file's evaluation mode ``args`` as a child of the measured code; its last stdout line is JSON."""
    done = subprocess.run([ctx["python"], str(Path(__file__).resolve()), *args], cwd=ctx["repo"], env=_child_env(ctx),
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"evaluation {args[0]} failed: {done.stderr.strip()[-400:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def execute(run: Run, ctx: dict) -> dict:
    """Run one child and return its record: the rows, the command, the commit, CPU seconds and load."""
    record = {"key": run.key, "group": run.group, "table": run.table, "command": run.shown,
              "commit": ctx["commit"], "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    try:
        if run.prepare is not None:
            run.prepare(run, ctx)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        done = subprocess.run([ctx["python"], *run.argv], cwd=ctx["repo"], env=_child_env(ctx), capture_output=True,
                              text=True)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        record.update(rc=done.returncode, wall_s=round(time.perf_counter() - t0, 1),
                      cpu_s=round(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime, 1),
                      load=round(os.getloadavg()[0], 1))
        record["rows"] = run.rows(run, done, ctx)
    except Exception as exc:  # a bench reports a failed row and goes on
        record.setdefault("rc", None)
        record["rows"] = [{"label": run.key, "cells": {"failed": f"{type(exc).__name__}: {exc}"[:400]}}]
    return record


def write_json(path: Path, data: dict) -> None:
    """Atomically: a temporary file, fsync, rename (an interrupted write leaves the old file)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1, ensure_ascii=False)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def run_bench(runs: list[Run], path: Path, label: str, ctx: dict, resume: bool, md: Path | None = None) -> dict:
    """Run ``runs`` one after the other, the JSON at ``path`` rewritten after each (and ``md``, its tables)."""
    data = {"label": label, "records": []}
    if path.is_file():
        if not resume:
            raise SystemExit(f"{path} exists: --resume to go on with it, or another --out / --label")
        data = json.loads(path.read_text())
    done_keys = {r["key"] for r in data["records"]}
    for run in runs:
        if run.key in done_keys:
            continue
        print(f"[{time.strftime('%H:%M:%S')}] {run.key}: {run.shown}", flush=True)
        record = execute(run, ctx)
        data["records"].append(record)
        write_json(path, data)
        if md is not None:
            md.write_text(render([data]))
        print(f"    exit {record.get('rc')}, {record.get('cpu_s')} CPU s (load {record.get('load')}), "
              f"{len(record['rows'])} rows", flush=True)
    return data


# ----------------------------------------------------------------------------------------------- tables


TABLE_ORDER = ("reconstruct", "autocal_real", "autocalibrate", "turntable", "zoo480", "zoo480_pairs", "synthetic",
               "zoo960", "walk")


def _cells_of(record: dict, row: dict, first: bool) -> dict:
    cells = {"commit": record.get("commit", "?"), **row["cells"]}
    cpu = "" if not first else f"{record.get('cpu_s', '–')} ({record.get('load', '–')})"
    cells["CPU s (load)"] = cpu
    return cells


def render(datas: list[dict]) -> str:
    """One markdown table per group and table of the bench JSONs ``datas`` (one column each): the rows of the same
    key one under the other; in the second and later, the cells that differ from the first in bold (the machine's
    cells, commit and CPU, never count)."""
    out = []
    labels = " → ".join(d["label"] for d in datas)
    tables: dict[tuple[int, str], dict[str, list]] = {}
    for k, data in enumerate(datas):
        for record in data["records"]:
            rows = tables.setdefault((record["group"], record["table"]), {})
            for n, row in enumerate(record["rows"]):
                rows.setdefault(row["label"], [None] * len(datas))[k] = (_cells_of(record, row, n == 0), record)
    n_changed = 0
    for (group, table), rows in sorted(tables.items(), key=lambda t: (t[0][0], TABLE_ORDER.index(t[0][1]))):
        columns: list[str] = ["commit"]
        for cols in rows.values():
            for entry in cols:
                for c in (entry[0] if entry else {}):
                    if c not in columns and c != "CPU s (load)":
                        columns.append(c)
        columns.append("CPU s (load)")
        out.append(f"\n### {group}. {GROUP_TITLES[group]}: {table} ({labels})\n")
        commands = sorted({e[1]["command"] for cols in rows.values() for e in cols if e})
        out.append("    " + commands[0] + (f"   (and {len(commands) - 1} more like it)" if len(commands) > 1 else ""))
        out.append("")
        out.append("| row | " + " | ".join(columns) + " |")
        out.append("|---" * (len(columns) + 1) + "|")
        for label, cols in rows.items():
            base = cols[0][0] if cols[0] else None
            for k, entry in enumerate(cols):
                shown = label if k == 0 else ""
                if entry is None:
                    out.append(f"| {shown} | {datas[k]['label']}: not run |" + " |" * (len(columns) - 1))
                    continue
                cells = entry[0]
                texts = []
                changed = False
                for c in columns:
                    value = cells.get(c, "")
                    if k > 0 and base is not None and c not in MACHINE_CELLS and value != base.get(c, ""):
                        changed = True
                        value = f"**{value or '(none)'}**"
                    texts.append(value.replace("|", "/"))
                n_changed += changed
                out.append(f"| {shown}{' (changed)' if changed else ''} | " + " | ".join(texts) + " |")
    if len(datas) > 1:
        out.append(f"\n{n_changed} rows changed (bold: the cells that differ from {datas[0]['label']}).")
    return "\n".join(out).lstrip("\n") + "\n"


# ----------------------------------------------------------------------------------------------- evaluations
# (run as children of the measured code: ``PYTHONPATH`` is the measured repository)


def _theta_within(camera, ocam, reach_px: float):
    """|θ - θ_OCamCalib| (deg) over bench/lens_zoo.py's grid of pixels within ``reach_px`` of OCamCalib's centre."""
    import numpy as np

    from bench.lens_zoo import compared_pixels

    row_c, col_c = ocam.center_rc
    px = compared_pixels(np.array([col_c, row_c]), reach_px)
    ours = np.arccos(np.clip(camera.pixels_to_rays(px)[:, 2], -1, 1))
    theirs = np.arccos(np.clip(ocam.pixels_to_rays(px)[:, 2], -1, 1))
    return np.degrees(np.abs(ours - theirs))


def _theta_cells(camera) -> dict:
    """θ of ``camera`` against OCamCalib's fisheye2 calibration: to 0.85 r_max along the row, within 250 px."""
    import numpy as np

    from bench.reconstruct_folder import theta_errors
    from core.io.ocamcalib import read_ocamcalib

    ocam = read_ocamcalib(FISHEYE2 / "calib_results.txt")
    t85, t250 = theta_errors(camera, ocam, 0.85), _theta_within(camera, ocam, 250.0)
    return {"θ err to 0.85 r_max": f"{np.median(t85):.3f} / {t85.max():.3f}",
            "θ err within 250 px": f"{np.median(t250):.3f} / {t250.max():.3f}"}


def _verdict(result: dict) -> str:
    v = result.get("verdict")
    status = v.get("status") if isinstance(v, dict) else v
    reasons = (v.get("reasons") if isinstance(v, dict) else None) or []
    warnings = result.get("warnings") or []
    trust = any("not trustworthy" in r for r in list(reasons) + list(warnings))
    text = f"{status}{', not trustworthy' if trust else ''}"
    if reasons:
        text += ": " + "; ".join(reasons)[:300]
    if warnings:
        text += f" ({len(warnings)} warnings: " + "; ".join(w[:80] for w in warnings)[:300] + ")"
    return text


def evaluate_project(folder: Path, result_json: Path, reference: str) -> dict:
    """The cells of one group-1 run: the verdict of the result JSON, the saved project's registered images,
    points, RMS, model and (fisheye2) θ against OCamCalib and rotations against the board."""
    import numpy as np

    from bench.reconstruct_folder import board_errors
    from core.io.project import load_project

    cells = {}
    if result_json.is_file():
        result = json.loads(result_json.read_text())
        cells["verdict"] = _verdict(result)
        if "rms_reprojection_px" in result:
            cells["RMS px"] = f"{result['rms_reprojection_px']:.3f}"
    if not cells.get("RMS px"):
        return cells
    project = load_project(folder)
    rec = project.reconstruction
    if rec is None:
        return cells
    cells["registered, points"] = f"{int(np.sum(rec.pose_valid))}/{len(project.images)}, {len(rec.points3d)}"
    camera = project.calibration
    cells["model"] = camera.model.name if camera is not None else "–"
    if reference == "fisheye2" and camera is not None:
        cells.update(_theta_cells(camera))
        board = board_errors(project)
        cells["rotation vs board"] = f"{np.median(board):.2f} / {board.max():.2f} ({len(board)})"
    return cells


def evaluate_pair(result_json: Path) -> dict:
    """The cells of one ``omnisfm autocalibrate`` run: verdict, the two-view warning, family / model, inliers,
    θ of its camera against OCamCalib."""
    from core.cameras.registry import camera_from_dict

    result = json.loads(result_json.read_text())
    camera = camera_from_dict(result["camera"])
    warned = any("two views do not determine" in w for w in result.get("warnings") or [])
    v = result.get("verdict")
    cells = {"verdict": v.get("status") if isinstance(v, dict) else str(v),
             "two-view warning": "yes" if warned else "no",
             "family / model": f"{result.get('family', '?')}/{camera.model.name}",
             "inliers": str(len(result.get("inliers") or []))}
    cells.update(_theta_cells(camera))
    return cells


def render_zoo(case: str, width: int) -> dict:
    """The zoo case's 8 views at ``width`` px in bench/lens_zoo.py's cache (rendered if missing)."""
    from bench.lens_zoo import zoo_images
    from core.synthetic.lens_zoo import lens_zoo

    images = zoo_images({c.name: c for c in lens_zoo(width)}[case], width, 8)
    return {"case": case, "views": len(images)}


def make_project(folder: Path, names: list[str]) -> dict:
    """A project of the images ``names`` in ``folder`` in that order (what a file dialog returns)."""
    from core.io.project import new_project, save_project

    save_project(new_project(folder, names), folder)
    return {"project": names}


# ----------------------------------------------------------------------------------------------- main


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--groups", type=int, nargs="+", default=[4, 1, 2, 5, 3], help="in the order given")
    ap.add_argument("--label", help="the column's name (default: the measured code's commit)")
    ap.add_argument("--out", type=Path, help="folder of LABEL.json and LABEL.md")
    ap.add_argument("--resume", action="store_true", help="go on with LABEL.json, skipping the runs already in it")
    ap.add_argument("--only", nargs="+", metavar="TEXT", help="only the runs whose key contains one of these")
    ap.add_argument("--rematch", action="store_true", help="the reconstructions of groups 1, 4 and 6 with --rematch "
                    "(SequenceOptions.rematch)")
    ap.add_argument("--repo", type=Path, default=REPO, help="the repository whose code is measured")
    ap.add_argument("--python", help="its interpreter (default: REPO/.venv/bin/python)")
    ap.add_argument("--compare", nargs="+", type=Path, metavar="JSON", help="print the tables of these columns")
    ap.add_argument("--table", type=Path, help="print the tables of one JSON")
    ap.add_argument("--make-project", nargs="+", help=argparse.SUPPRESS)       # internal: FOLDER NAMES...
    ap.add_argument("--evaluate-project", nargs=3, help=argparse.SUPPRESS)    # internal: FOLDER RESULT REFERENCE
    ap.add_argument("--evaluate-pair", help=argparse.SUPPRESS)                # internal: RESULT
    ap.add_argument("--render-zoo", nargs=2, help=argparse.SUPPRESS)          # internal: CASE WIDTH
    args = ap.parse_args(argv)
    if args.make_project:
        print(json.dumps(make_project(Path(args.make_project[0]), args.make_project[1:])))
        return 0
    if args.evaluate_project:
        folder, result, reference = args.evaluate_project
        print(json.dumps(evaluate_project(Path(folder), Path(result), reference), ensure_ascii=False))
        return 0
    if args.render_zoo:
        print(json.dumps(render_zoo(args.render_zoo[0], int(args.render_zoo[1]))))
        return 0
    if args.evaluate_pair:
        print(json.dumps(evaluate_pair(Path(args.evaluate_pair)), ensure_ascii=False))
        return 0
    if args.compare or args.table:
        paths = args.compare or [args.table]
        print(render([json.loads(p.read_text()) for p in paths]), end="")
        return 0
    repo = args.repo.resolve()
    python = args.python or str(repo / ".venv" / "bin" / "python")
    commit = code_commit(repo)
    label = args.label or commit
    out = args.out or Path(tempfile.gettempdir()) / "generalisation"
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.gettempdir()) / "generalisation_work" / label     # the runs' fresh copies and outputs
    work.mkdir(parents=True, exist_ok=True)
    runs = runs_of(args.groups, work, args.rematch)
    if args.only:
        runs = [r for r in runs if any(t in r.key for t in args.only)]
    ctx = {"repo": repo, "python": python, "commit": commit}
    run_bench(runs, out / f"{label}.json", label, ctx, args.resume, out / f"{label}.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
