"""Benchmark deftransfer on the reference data: stage timings, whole CLI jobs, memory, error.

    python scripts/bench.py [--data ../shared/data] [--solvers cvxopt,splu,cholmod] [--html]
    python scripts/bench.py --scale [--solvers auto-fast,auto-default-install]
                                    [--cases 1,2,3,4] [--timeout 600]
    python scripts/bench.py --face [--solvers cvxopt,splu,cholmod] [--pair-weights count,area]
    python scripts/bench.py --horse [--solvers cholmod] [--pair-weights count,area]
    python scripts/bench.py --pose-stages [--pose-batch 64] [--rounds 3] [--against CHECKOUT]
    python scripts/bench.py --batch [--frames 100] [--repeat 3]
    python scripts/bench.py --table [--rounds 3] [--frames 100] [--formats pc2,mdd,npz,glb,obj]
                                    [--shapes 52]

``--scale`` builds scan-sized meshes from the horse and camel by midpoint subdivision
(markers kept: the original vertices keep their indices), writes them as OBJ files and
times, per solver, ``deftransfer correspond`` and ``deftransfer transfer`` of three poses
as CLI processes (wall time and peak RSS; stopped after --timeout seconds), with the
growth exponents between sizes.

``--pose-stages`` splits the in-process transfer of 64 poses (interpolated from the clip's,
in batches of --pose-batch) of horse -> camel and cat -> lion into its stages, in ms per
pose of process CPU time (``Transfer.timings`` on ``time.process_time``: less sensitive
to a shared machine's load than wall time), with the wall and CPU time per pose, best of
--rounds runs. ``--against CHECKOUT``
runs the same in a process per round for another checkout's ``deftransfer`` too,
interleaved with this one's, and prints the two side by side (a checkout whose Transfer
has no ``timings`` gives totals only).

``--table`` is issue 29's table, in CPU seconds of the default install (cvxopt,
scikit-sparse and pypardiso hidden): the horse -> camel whole job beside the prototype
(scripts/bench_prototype.py's processes, --rounds interleaved rounds, medians), the job's
parts in one process (reading, the correspondence beside the prototype's, the transfer's
factorisation, --frames clip poses in process), a --frames-frame gallop per format through
``deftransfer transfer`` (the whole process per frame, and per frame beyond a one-frame
run: the start-up, reading and factorisation taken out) and --shapes blendshapes on the ICT
head (scripts/bench_shapes.py's case).

``--pair-weights count,area`` transfers with each ``pair_weight`` setting: an error column
per weighting (reference data), a row per weighting (``--face``, ``--horse``: the horse onto
itself re-meshed, scripts/horse_case.py, with exact truth).

``--batch`` runs ``deftransfer batch`` (:func:`deftransfer.batch.run_batch`) of 2 targets
x 4 clips on a local Dask cluster of 1 and then 2 worker processes, interleaved, --repeat
rounds: the horse's ten poses looped into four pc2 clips of --frames frames, onto the
camel twice (the second with ``pair_weight: area``), pc2 results. It reports the best
wall time of each (the cluster already started), the speed-up, and each worker's peak RSS
(``getrusage`` in the workers, asked through ``client.run``).

Runs with one BLAS thread (OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=1), as the README's
figures do. Stage timings are measured in-process (best of --repeat for the per-pose
time); "whole job" is ``deftransfer correspond`` + ``deftransfer transfer`` as two CLI
processes with OBJ output: the best wall time of --repeat runs (shared machines are
noisy; the best run is the reproducible one), and the largest peak RSS.
"""

from __future__ import annotations

import argparse
import itertools
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import platform  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from deftransfer import Settings, Transfer, correspond  # noqa: E402
from deftransfer.geometry import bbox_diagonal  # noqa: E402
from deftransfer.io import obj_bytes, read_config, read_obj, read_obj_pose  # noqa: E402
from deftransfer.linalg import backend_available  # noqa: E402
from deftransfer.poses import pose_scale_estimate  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def datasets(data: Path) -> list[tuple[str, Path, str | None]]:
    """(name, config, pose scale) of every dataset whose files exist."""
    found = [
        ("horse → camel", data / "sumner" / "markers-horse-camel.yml", None),
        ("cat → lion", data / "sumner" / "markers-cat-lion.yml", None),
        ("low-poly cat → dog", data / "lowpoly" / "markers-cat-dog.yml", "auto"),
        ("demo", ROOT / "deftransfer" / "demo" / "demo.yaml", None),
    ]
    return [d for d in found if d[1].is_file()]


def run_cli(args: list[str]) -> tuple[float, float]:
    """Run ``python -m deftransfer ARGS``; returns (wall seconds, peak RSS in MiB)."""
    from bench_prototype import process_usage

    wall, _, rss = process_usage([sys.executable, "-m", "deftransfer", *args], cwd=None)
    return wall, rss


def folder_size(path: Path) -> float:
    return sum(p.stat().st_size for p in path.iterdir() if p.is_file()) / 2**20


def error_against(config, results: np.ndarray) -> str:
    """Mean RMS / mean max / max distance to the config's target poses, % of bbox diagonal."""
    if len(config.target_poses) != len(results):
        return ""
    target = read_obj(config.target_reference)
    diag = bbox_diagonal(target.V)
    rms, worst = [], []
    for path, V in zip(config.target_poses, results, strict=True):
        d = V - read_obj_pose(path, target)
        d -= d.mean(0)
        e = np.linalg.norm(d, axis=1) / diag * 100
        rms.append(np.sqrt((e**2).mean()))
        worst.append(e.max())
    return f"{np.mean(rms):.2f} / {np.mean(worst):.2f} / {np.max(worst):.2f}"


def error_column(weight: str, pair_weights: tuple[str, ...]) -> str:
    """The error column of a weighting: "error", or "error (area)" beside others."""
    return "error" if pair_weights == ("count",) else f"error ({weight})"


def bench(name: str, config_path: Path, pose_scale: str | None, solver: str, html: bool,
          repeat: int, pair_weights: tuple[str, ...] = ("count",)) -> dict:
    row: dict = {"dataset": name, "solver": solver}
    t0 = time.perf_counter()
    config = read_config(config_path)
    source, target = read_obj(config.source_reference), read_obj(config.target_reference)
    poses = np.stack([read_obj_pose(p, source) for p in config.source_poses])
    row["load"] = time.perf_counter() - t0
    if pose_scale == "auto":
        poses = poses * pose_scale_estimate(source.V, source.F, poses)
    row["size"] = (f"{len(source.V)}/{len(target.V)} v, {len(config.markers)} markers, "
                   f"{len(poses)} poses")
    settings = Settings.from_mapping(config.settings).replace(solver=solver)
    corr = correspond(V_source=source.V, F_source=source.F, V_target=target.V,
                      F_target=target.F, markers=config.markers, settings=settings)
    row["correspondence"] = corr.timings["deformation"]
    row["matching"] = corr.timings["matching"]
    for weight in pair_weights:  # timings of the first, an error per weighting
        t0 = time.perf_counter()
        solver_ = Transfer(V_source=source.V, F_source=source.F, V_target=target.V,
                           F_target=target.F, pairs=corr.pairs, markers=corr.markers,
                           similarity=corr.similarity, solver=solver, pair_weight=weight)
        row.setdefault("factorisation", time.perf_counter() - t0)
        per_pose = []
        for _ in range(repeat if "per pose" not in row else 1):
            t0 = time.perf_counter()
            results = solver_.transfer_many(poses)
            per_pose.append((time.perf_counter() - t0) / len(poses))
        row.setdefault("per pose", min(per_pose))
        row[error_column(weight, pair_weights)] = error_against(config, results)
    t0 = time.perf_counter()
    for V in results:
        obj_bytes(target, V)
    row["write per pose"] = (time.perf_counter() - t0) / len(poses)

    scale = ["--pose-scale", pose_scale] if pose_scale else []
    with tempfile.TemporaryDirectory() as tmp:
        import yaml

        settings_file = Path(tmp) / "settings.yml"
        settings_file.write_text(yaml.safe_dump({"settings": config.settings or {}}))

        def job(out: Path, html: bool) -> tuple[float, float]:
            flags = ["-q", "--out", str(out)] + ([] if html else ["--no-html"])
            w1, rss1 = run_cli(["correspond", str(config.source_reference),
                                str(config.target_reference), str(config_path), "--solver",
                                solver, "--settings", str(settings_file),
                                "--pair-weight", pair_weights[0], *flags])
            w2, rss2 = run_cli(["transfer", "--poses", *map(str, config.source_poses), *scale,
                                *flags])
            return w1 + w2, max(rss1, rss2)

        runs = [job(Path(tmp) / f"run{i}", html=False) for i in range(repeat)]
        row["whole job"] = min(w for w, _ in runs)
        row["peak RSS"] = max(r for _, r in runs)
        if html:
            html_runs = [job(Path(tmp) / f"html{i}", html=True) for i in range(repeat)]
            row["whole job + HTML"] = min(w for w, _ in html_runs)
            row["output MB"] = folder_size(Path(tmp) / "html0")
    return row


# --------------------------------------------------------------------------------------
# --scale: subdivided horse and camel

#: (source subdivision levels, target subdivision levels): 16.8k -> 43.8k, 175k, 701k
#: triangles, and 269k -> 43.8k.
SCALE_CASES = {1: (0, 0), 2: (0, 1), 3: (0, 2), 4: (2, 0)}


def subdivide(V: np.ndarray, F: np.ndarray, levels: int) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint subdivision (each triangle into four), ``levels`` times; deterministic.

    ``V`` is (n, 3) or a stack of poses (P, n, 3) of one mesh. The original vertices
    keep their indices (so markers stay valid); edge midpoints follow, in sorted edge order.
    """
    for _ in range(levels):
        n = V.shape[-2]
        edges, inverse = np.unique(np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1),
                                   axis=0, return_inverse=True)
        ab, bc, ca = (inverse.reshape(-1, 3) + n).T
        a, b, c = F.T
        V = np.concatenate([V, V[..., edges, :].mean(axis=-2)], axis=-2)
        F = np.concatenate([np.stack(t, axis=1) for t in
                            ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return V, F


def scale_case(data: Path, case: int, poses: int = 3):
    """(source V, F, poses, target V, F, markers) of a --scale case."""
    config = read_config(data / "sumner" / "markers-horse-camel.yml")
    source, target = read_obj(config.source_reference), read_obj(config.target_reference)
    P = np.stack([read_obj_pose(p, source) for p in config.source_poses[:poses]])
    ls, lt = SCALE_CASES[case]
    (Vs, Fs), (Ps, _) = subdivide(source.V, source.F, ls), subdivide(P, source.F, ls)
    Vt, Ft = subdivide(target.V, target.F, lt)
    return Vs, Fs, Ps, Vt, Ft, config.markers


def write_scale_case(data: Path, case: int, folder: Path) -> tuple[list[str], int, int]:
    """Write a --scale case's meshes, markers and 3 poses as files: (their paths, source
    triangles, target triangles)."""
    from deftransfer.io import mesh_from_arrays, obj_bytes
    from deftransfer.output import write_bytes_atomic

    Vs, Fs, poses, Vt, Ft, markers = scale_case(data, case)
    folder.mkdir(parents=True)
    paths = [folder / "source.obj", folder / "target.obj", folder / "markers.txt"]
    write_bytes_atomic(paths[0], obj_bytes(mesh_from_arrays(Vs, Fs), Vs))
    write_bytes_atomic(paths[1], obj_bytes(mesh_from_arrays(Vt, Ft), Vt))
    paths[2].write_text("".join(f"{s} {t}\n" for s, t in markers))
    for i, V in enumerate(poses):
        paths.append(folder / f"pose-{i + 1}.obj")
        write_bytes_atomic(paths[-1], obj_bytes(mesh_from_arrays(V, Fs), V))
    return [str(p) for p in paths], len(Fs), len(Ft)


#: ``--scale`` pseudo-solvers: ``auto`` in a process of an install
#: (:data:`bench_prototype.HIDDEN`: the modules it cannot import). ``auto-fast`` is what
#: ``pip install "deftransfer[fast]"`` runs (cvxopt, no scikit-sparse nor pypardiso);
#: ``auto-default-install`` what ``pip install deftransfer`` runs (none: SuperLU).
#: ``auto-without-cholmod``, the same as the default install, is its name of earlier tables.
INSTALLS = {"auto-fast": "fast", "auto-default-install": "default",
            "auto-without-cholmod": "default"}


def cli_command(solver: str) -> tuple[list[str], str]:
    """The command that runs deftransfer for a ``--solvers`` entry, and its --solver."""
    from bench_prototype import deftransfer_argv

    if solver in INSTALLS:
        return deftransfer_argv(INSTALLS[solver], []), "auto"
    return [sys.executable, "-m", "deftransfer"], solver


def run_job(args: list[str], timeout: float, solver: str = "auto") -> dict:
    """``deftransfer ARGS --solver SOLVER`` as a process: wall time, peak RSS (MiB) and
    stdout, or why it failed (stopped after ``timeout`` seconds). Its output is quiet and
    short, so the pipes are read after it ends, as in :func:`run_cli`."""
    import threading

    command, solver = cli_command(solver)
    t0 = time.perf_counter()
    proc = subprocess.Popen([*command, *args, "--solver", solver],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    timer = threading.Timer(timeout, proc.kill)
    timer.start()
    _, status, usage = os.wait4(proc.pid, 0)
    timer.cancel()
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    out, err = proc.stdout.read().decode(), proc.stderr.read().decode()
    proc.stdout.close()
    proc.stderr.close()
    if proc.returncode < 0:
        return {"failed": f"stopped after {timeout:.0f} s"}
    if proc.returncode != 0:
        return {"failed": (err.strip().splitlines() or ["failed"])[-1]}
    return {"time": wall, "rss": usage.ru_maxrss / 1024, "out": out}


#: Growth exponents are measured from the previous size of the same series.
SCALE_PREVIOUS = {2: 1, 3: 2, 4: 1}


def scale_cell(r: dict, base: dict | None, prev: dict | None, grown: float) -> str:
    """A table cell: wall time and peak memory, the transfer's factorisation and time per
    pose, and growth: time against case 1, and the exponent ``log(time ratio) /
    log(size ratio)`` from the previous size of the series."""
    import re

    if "failed" in r:
        return f"failed: {r['failed']}"
    text = f"{r['time']:.1f} s, {r['rss']:.0f} MiB"
    found = re.search(r"factorisation ([\d.]+) s \(([\w-]+)\), ([\d.]+) ms per pose", r["out"])
    if found:
        text += f"; factorisation {found[1]} s ({found[2]}), {found[3]} ms/pose"
    if base and "failed" not in base:
        text += f"; {r['time'] / base['time']:.1f}x case 1"
    if prev and "failed" not in prev:
        text += f", exponent {np.log(r['time'] / prev['time']) / np.log(grown):.2f}"
    return text


def scale_main(args: argparse.Namespace) -> None:
    cases = [int(c) for c in args.cases.split(",")]
    solvers = args.solvers.split(",")
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, one BLAS thread\n")
    print("| case (source -> target triangles) | solver | correspond | transfer of 3 poses |")
    print("|---|---|---|---|", flush=True)
    done: dict = {}
    sizes: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases:
            paths, n_s, n_t = write_scale_case(args.data, case, Path(tmp) / f"case-{case}")
            sizes[case] = n_s * n_t
            source, target, markers, *poses = paths
            for solver in solvers:
                out = ["--out", str(Path(tmp) / f"case-{case}" / solver), "-q", "--no-html"]
                c = run_job(["correspond", source, target, markers, *out], args.timeout, solver)
                t = (run_job(["transfer", "--poses", *poses, *out], args.timeout, solver)
                     if "failed" not in c else {"failed": "no correspondence"})
                done[solver, case] = (c, t)
                first = done.get((solver, 1)) if case != 1 else None
                before = SCALE_PREVIOUS.get(case)
                prev = done.get((solver, before))
                grown = sizes[case] / sizes[before] if prev else 1.0
                print(f"| {n_s / 1e3:.1f}k -> {n_t / 1e3:.1f}k | {solver} | "
                      f"{scale_cell(c, first and first[0], prev and prev[0], grown)} | "
                      f"{scale_cell(t, first and first[1], prev and prev[1], grown)} |",
                      flush=True)
            shutil.rmtree(Path(tmp) / f"case-{case}")


# --face: the ICT blendshapes onto another face (scripts/face_case.py), with exact truth


def face_main(args) -> None:
    """Correspondence, and transfer without and with ``still``: times, factorisations, errors."""
    from face_case import build_face_case, face_errors

    from deftransfer.settings import Constraints

    case = build_face_case(args.data / "ict-face")
    print(f"ICT face: {len(case.V_source)} v generic -> {len(case.V_target)} v other identity "
          f"(re-meshed, x1.7, turned, moved), {len(case.markers)} markers, "
          f"{len(case.names)} expressions; one BLAS thread\n")
    cols = ["solver", "constraints", "pair weight", "correspondence", "factorisation",
            "factorisations", "per pose", "motion error", "still drift max / rms"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for solver in args.solvers.split(","):
        t0 = time.perf_counter()
        corr = correspond(V_source=case.V_source, F_source=case.F_source,
                          V_target=case.V_target, F_target=case.F_target,
                          markers=case.markers, settings=Settings(solver=solver))
        t_corr = time.perf_counter() - t0
        for still, weight in itertools.product((None, True), args.pair_weights):
            t0 = time.perf_counter()
            tr = Transfer(V_source=case.V_source, F_source=case.F_source,
                          V_target=case.V_target, F_target=case.F_target, pairs=corr.pairs,
                          markers=corr.markers, similarity=corr.similarity,
                          constraints=Constraints(still=still), solver=solver,
                          pair_weight=weight)
            t_fact = time.perf_counter() - t0
            t0 = time.perf_counter()
            results = tr.transfer_many(case.source_poses)
            per_pose = (time.perf_counter() - t0) / len(results)
            e = face_errors(results, case)
            print(f"| {solver} | {'still' if still else 'none'} | {weight} | {t_corr:.2f} s | "
                  f"{t_fact:.2f} s | {tr.factorisations} | {1e3 * per_pose:.0f} ms | "
                  f"{e['motion_error_percent']:.1f} % (worst {e['worst_motion_error_percent']:.1f}"
                  f" %) | {e['still_drift_max_percent']:.3f} / {e['still_drift_rms_percent']:.4f}"
                  " % |")
    print("\nmotion error: rms |result - truth| / rms |truth - rest| (no alignment), mean over "
          "the expressions; still drift: vertices the truth leaves at rest, % of the face's size")


# --horse: the horse onto itself re-meshed (scripts/horse_case.py), with exact truth

#: (name, sqrt(3) rounds in the head and neck, reversed: the re-meshed horse is the source).
HORSE_CASES = (
    ("horse -> re-meshed", 0, False),
    ("horse -> re-meshed, head x3 finer", 1, False),
    ("re-meshed, head x3 finer -> horse", 1, True),
)


def horse_main(args) -> None:
    """Correspondence, then a transfer per pair weighting: distance to the exact truth."""
    from face_case import FaceCase
    from horse_case import build_horse_case, truth_errors

    print("The horse's 10 poses onto the horse re-meshed on its edge midpoints (x1.3, turned, "
          "moved; the head and neck finer by sqrt(3) subdivision), and back; one BLAS thread\n")
    cols = ["case", "solver", "pair weight", "triangles", "pairs per target triangle",
            "correspondence", "factorisation", "per pose", "error", "motion error"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for name, levels, reverse in HORSE_CASES:
        c = build_horse_case(args.data / "sumner", levels)
        if reverse:
            c = FaceCase(V_source=c.V_target, F_source=c.F_target, source_poses=c.truth,
                         V_target=c.V_source, F_target=c.F_source, truth=c.source_poses,
                         markers=c.markers[:, ::-1].copy(), names=c.names)
        for solver in args.solvers.split(","):
            t0 = time.perf_counter()
            corr = correspond(V_source=c.V_source, F_source=c.F_source, V_target=c.V_target,
                              F_target=c.F_target, markers=c.markers,
                              settings=Settings(solver=solver))
            t_corr = time.perf_counter() - t0
            per_target = len(corr.pairs) / len(c.F_target)
            for weight in args.pair_weights:
                t0 = time.perf_counter()
                tr = Transfer(V_source=c.V_source, F_source=c.F_source, V_target=c.V_target,
                              F_target=c.F_target, pairs=corr.pairs, markers=corr.markers,
                              similarity=corr.similarity, solver=solver, pair_weight=weight)
                t_fact = time.perf_counter() - t0
                t0 = time.perf_counter()
                results = tr.transfer_many(c.source_poses)
                per_pose = (time.perf_counter() - t0) / len(results)
                e = truth_errors(results, c)
                motion = c.truth - c.V_target
                rel = (np.sqrt(((results - c.truth) ** 2).sum(-1).mean(-1))
                       / np.sqrt((motion**2).sum(-1).mean(-1)))
                print(f"| {name} | {solver} | {weight} | {len(c.F_source)} -> "
                      f"{len(c.F_target)} | {per_target:.2f} | {t_corr:.2f} s | {t_fact:.2f} s | "
                      f"{1e3 * per_pose:.0f} ms | {e['rms_percent']:.3f} / "
                      f"{e['mean_max_percent']:.2f} / {e['max_percent']:.2f} % | "
                      f"{100 * rel.mean():.2f} % |", flush=True)
    print("\nerror: distance to the truth, mean RMS / mean max / max over the poses, % of the "
          "target's bbox diagonal (each pose's mean difference taken out); motion error: as "
          "--face's")


# --pose-stages: where a pose's time goes, per stage

#: (name, config) of the --pose-stages cases, under --data.
POSE_STAGE_CASES = (("horse → camel", "sumner/markers-horse-camel.yml"),
                    ("cat → lion", "sumner/markers-cat-lion.yml"))
POSE_STAGES = ("frames", "rhs", "still", "factorisation", "solve", "contacts", "placement",
               "pieces")


def clip_poses(poses: np.ndarray, count: int) -> np.ndarray:
    """``count`` poses evenly spaced along the clip ``poses`` (P, n, 3), looped, each
    interpolated linearly between its two neighbours."""
    t = np.arange(count) * len(poses) / count
    i = np.floor(t).astype(int)
    w = (t - i)[:, None, None]
    return (1 - w) * poses[i] + w * poses[(i + 1) % len(poses)]


def pose_stage_rows(data: Path, batch: int, repeat: int, count: int = 64) -> list[dict]:
    """Per case: the best of ``repeat`` transfers of ``count`` poses in batches of
    ``batch``: wall and CPU ms per pose, and each stage's CPU ms per pose."""
    rows = []
    for name, relative in POSE_STAGE_CASES:
        config = read_config(data / relative)
        source, target = read_obj(config.source_reference), read_obj(config.target_reference)
        poses = clip_poses(np.stack([read_obj_pose(p, source) for p in config.source_poses]),
                           count)
        corr = correspond(V_source=source.V, F_source=source.F, V_target=target.V,
                          F_target=target.F, markers=config.markers,
                          settings=Settings.from_mapping(config.settings))
        solver = Transfer(V_source=source.V, F_source=source.F, V_target=target.V,
                          F_target=target.F, pairs=corr.pairs, markers=corr.markers,
                          similarity=corr.similarity)
        solver.clock = time.process_time  # stages in CPU time: less load-sensitive
        solver.transfer_many(poses[:batch])  # warm: first-call allocations, imports
        best: dict | None = None
        for _ in range(repeat):
            if hasattr(solver, "timings"):
                solver.timings.clear()
            wall, cpu = time.perf_counter(), time.process_time()
            for i in range(0, count, batch):
                solver.transfer_many(poses[i:i + batch])
            row = {"wall": (time.perf_counter() - wall) / count * 1e3,
                   "cpu": (time.process_time() - cpu) / count * 1e3}
            row.update({k: v / count * 1e3 for k, v in getattr(solver, "timings", {}).items()})
            if best is None or row["cpu"] < best["cpu"]:
                best = row
        rows.append({"case": name, "target vertices": len(target.V), "backend": solver.backend,
                     **best})
    return rows


def pose_stages_main(args: argparse.Namespace) -> None:
    import json

    if args.json:  # one round, for --against's parent
        print(json.dumps(pose_stage_rows(args.data, args.pose_batch, args.repeat)))
        return
    trees = {"this": ROOT} | ({"against": args.against.resolve()} if args.against else {})
    runs: dict[tuple[str, str], list[dict]] = {}
    for _ in range(args.rounds):
        for label, tree in trees.items():  # interleaved: the load drifts alike for both
            if args.against:
                env = dict(os.environ, PYTHONPATH=str(tree))
                out = subprocess.run(
                    [sys.executable, str(Path(__file__).resolve()), "--pose-stages", "--json",
                     "--data", str(args.data), "--pose-batch", str(args.pose_batch),
                     "--repeat", "1"], env=env, check=True, capture_output=True, text=True)
                rows = json.loads(out.stdout)
            else:
                rows = pose_stage_rows(args.data, args.pose_batch, 1)
            for row in rows:
                runs.setdefault((label, row["case"]), []).append(row)
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, one BLAS thread; "
          f"64 poses in batches of {args.pose_batch}, best of {args.rounds} rounds"
          + (", interleaved" if args.against else "") + "\n")
    cols = ["case", "code", "backend", *POSE_STAGES, "per pose (wall)", "per pose (CPU)"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for (label, case), rows in runs.items():
        best = min(rows, key=lambda r: r["cpu"])
        wall = min(r["wall"] for r in rows)
        code = str(trees[label]) if args.against else "this"
        cells = [f"{best[k]:.2f}" if k in best else "" for k in POSE_STAGES]
        print(f"| {case} | {code} | {best['backend']} | " + " | ".join(cells)
              + f" | {wall:.2f} ms | {best['cpu']:.2f} ms |")
    print("\nms per pose; the stages are CPU time, of the round with the least: frames (pose "
          "checks, the source's motion and frames), rhs (right-hand sides), still (constraint "
          "sets), factorisation (of still sets), solve (back-substitutions), contacts, "
          "placement (parts and orphans), pieces (rigid and still); wall: the best round's")


def write_batch_case(data: Path, folder: Path, frames: int) -> Path:
    """The horse -> camel cast of ``--batch``: four pc2 clips and the manifest."""
    import yaml

    from deftransfer.io import PoseSet, mesh_from_arrays, pc2_bytes

    config = read_config(data / "sumner" / "markers-horse-camel.yml")
    source = read_obj(config.source_reference)
    V = np.stack([read_obj_pose(p, source) for p in config.source_poses])
    clips = []
    for k in range(4):
        order = (np.arange(frames) * (k + 1)) % len(V)
        poses = PoseSet(mesh=mesh_from_arrays(source.V, source.F), V_poses=V[order],
                        names=tuple(f"f{i}" for i in range(frames)), comments=("",) * frames,
                        name=f"clip{k}")
        (folder / f"clip{k}.pc2").write_bytes(pc2_bytes(poses))
        clips.append(f"clip{k}.pc2")
    camel = {"reference": str(config.target_reference), "markers": str(config.path)}
    manifest = {"source": {"reference": str(config.source_reference)}, "clips": clips,
                "targets": [{"name": "camel", **camel},
                            {"name": "camel-area", **camel,
                             "settings": {"pair_weight": "area"}}],
                "output": {"formats": ["pc2"]}}
    path = folder / "batch.yaml"
    path.write_text(yaml.safe_dump(manifest))
    return path


def worker_usage(client) -> list[tuple[float, float]]:
    """Each worker process's (peak RSS so far in MiB, CPU seconds so far); Linux reports
    ru_maxrss in KiB, macOS in bytes."""

    def usage() -> tuple[float, float]:
        import resource

        r = resource.getrusage(resource.RUSAGE_SELF)
        rss = r.ru_maxrss / 1024 if sys.platform != "darwin" else r.ru_maxrss / 2**20
        return rss, r.ru_utime + r.ru_stime

    return sorted(client.run(usage).values())


def batch_main(args) -> None:
    from deftransfer.batch import dask_client, run_batch

    best: dict[int, float] = {}
    peaks: dict[int, list[float]] = {}
    idle: dict[int, list[float]] = {}
    cpu: dict[int, float] = {}  # the workers' CPU seconds of the best run
    busy: dict[int, float] = {}  # the tasks' own wall seconds, summed, of the best run
    with tempfile.TemporaryDirectory() as tmp:
        manifest = write_batch_case(args.data, Path(tmp), args.frames)
        for round_ in range(args.repeat):
            for n in (1, 2):
                with dask_client(workers=n) as client:
                    before = worker_usage(client)
                    idle[n] = [rss for rss, _ in before]
                    t0 = time.perf_counter()
                    report = run_batch(manifest, out_dir=Path(tmp) / f"out-{round_}-{n}",
                                       scheduler=client.scheduler.address)
                    seconds = time.perf_counter() - t0
                    assert not report.failed, report.failed
                    after = worker_usage(client)
                    if seconds < best.get(n, float("inf")):
                        best[n] = seconds
                        cpu[n] = sum(c for _, c in after) - sum(c for _, c in before)
                        busy[n] = sum(row.seconds for row in report.rows)
                    peaks[n] = [max(a, b) for a, b in zip(
                        [rss for rss, _ in after], peaks.get(n, [0.0] * n), strict=True)]
                print(f"  round {round_ + 1}, {n} worker(s): {seconds:.2f} s", file=sys.stderr)
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f} at the end, Python "
          f"{platform.python_version()}, one BLAS thread per worker")
    print(f"2 targets (horse -> camel, pair_weight count and area) x 4 clips of {args.frames} "
          f"frames, pc2; best of {args.repeat}, interleaved\n")
    print("| workers | wall time | speed-up | tasks' seconds, summed | workers' CPU | "
          "peak RSS per worker (idle worker) |")
    print("|---|---|---|---|---|---|")
    for n in (1, 2):
        rss = ", ".join(f"{p:.0f} MiB" for p in peaks[n])
        print(f"| {n} | {best[n]:.2f} s | {best[1] / best[n]:.2f}x | {busy[n]:.1f} s | "
              f"{cpu[n]:.1f} s | {rss} ({max(idle[n]):.0f} MiB) |")


# --------------------------------------------------------------------------------------
# --table: issue 29's table, the prototype beside us in the same run

def table_parts(data: Path, frames: int, shapes: int) -> dict:
    """CPU seconds of the horse -> camel job's parts in this process (the parent hides the
    modules the default install lacks), of the prototype's correspondence, of ``frames``
    clip poses in process, and of ``shapes`` blendshapes on the ICT head (if there)."""
    import prototype
    from bench_shapes import head_case, timed

    from deftransfer.settings import POSE_BATCH, Constraints

    cpu = time.process_time
    row: dict = {}
    config = read_config(data / "sumner" / "markers-horse-camel.yml")
    t = cpu()
    source, target = read_obj(config.source_reference), read_obj(config.target_reference)
    poses = np.stack([read_obj_pose(p, source) for p in config.source_poses])
    row["reading"] = cpu() - t
    t = cpu()
    corr = correspond(V_source=source.V, F_source=source.F, V_target=target.V,
                      F_target=target.F, markers=config.markers,
                      settings=Settings.from_mapping(config.settings))
    row["correspondence"] = cpu() - t
    t = cpu()
    prototype.match(prototype.correspond(source.V, source.F, target.V, target.F,
                                         config.markers), source.F, target.V, target.F)
    row["prototype correspondence"] = cpu() - t
    t = cpu()
    solver = Transfer(V_source=source.V, F_source=source.F, V_target=target.V,
                      F_target=target.F, pairs=corr.pairs, markers=corr.markers,
                      similarity=corr.similarity)
    row["factorisation"], row["backend"] = cpu() - t, solver.backend
    clip = clip_poses(poses, frames)
    t = cpu()
    for i in range(0, frames, POSE_BATCH):
        solver.transfer_many(clip[i:i + POSE_BATCH])
    row["per pose"] = (cpu() - t) / frames
    if (data / "ict-head").is_dir():
        V, F, V_t, head_shapes, _, markers, _, _, src = head_case(data / "ict-head", shapes)
        same = np.c_[np.arange(len(F)), np.arange(len(F))]
        t = cpu()
        shape_solver = Transfer(V_source=V, F_source=F, V_target=V_t, F_target=F, pairs=same,
                                markers=markers, constraints=Constraints().for_shapes(),
                                source_parts=src.parts, target_parts=src.parts)
        row["head factorisation"] = cpu() - t
        row["per shape"] = timed(shape_solver, head_shapes)[1] / len(head_shapes)
        row["head"] = f"{len(V)} vertices, {len(head_shapes)} shapes"
    return row


def table_main(args: argparse.Namespace) -> None:
    """The whole job beside the prototype (interleaved rounds, CPU medians), the job's
    parts in process, a clip per format through the CLI and a blendshape set: all in CPU
    seconds of the default install, one BLAS thread."""
    import json
    import statistics

    sys.path.insert(0, str(ROOT / "scripts"))  # the child is run by path
    from bench_clip import correspondence as clip_correspondence
    from bench_clip import write_gallop
    from bench_prototype import deftransfer_argv, deftransfer_command, hiding
    from bench_prototype import timed as timed_process

    if args.json:  # the parts, for the parent
        print(json.dumps(table_parts(args.data, args.frames, args.shapes)))
        return
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "deftransfer")],
                   check=True, env=dict(os.environ, PYTHONDONTWRITEBYTECODE=""))
    load = [os.getloadavg()[0]]
    config = args.data / "sumner" / "markers-horse-camel.yml"
    jobs: dict[str, list[float]] = {"prototype": [], "deftransfer": []}
    cli: dict[tuple[int, str], float] = {}
    formats = args.formats.split(",")
    hide = hiding("default")  # the modules the default install lacks
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for r in range(args.rounds):
            runs = (("prototype", [sys.executable, str(ROOT / "scripts" / "prototype.py"),
                                   str(config), str(folder / f"p{r}")]),
                    ("deftransfer", deftransfer_command("default", config, folder / f"d{r}")))
            for name, command in runs if r % 2 == 0 else runs[::-1]:
                jobs[name].append(timed_process(command)[1])
            print(f"  whole job, round {r + 1} done", file=sys.stderr)
        child = subprocess.run(
            [sys.executable, "-c", f"import runpy, sys; {hide}sys.argv = sys.argv[1:]; "
             "runpy.run_path(sys.argv[0], run_name='__main__')", str(Path(__file__).resolve()),
             "--table", "--json", "--data", str(args.data), "--frames", str(args.frames),
             "--shapes", str(args.shapes)], capture_output=True, text=True, cwd=ROOT)
        if child.returncode:
            raise SystemExit(f"the parts' process failed:\n{child.stderr}")
        parts = json.loads(child.stdout)
        print("  parts done", file=sys.stderr)
        corr = clip_correspondence(args.data, folder, False, False)
        for frames in (1, args.frames):  # one frame: the start-up, factorisation, reading
            clip = folder / f"gallop-{frames}.pc2"
            write_gallop(args.data, frames, clip)
            for fmt in formats:
                out = folder / "out"
                cli[frames, fmt] = timed_process(deftransfer_argv("default", [
                    "transfer", "--poses", str(clip), "--correspondence", str(corr),
                    "--out", str(out), "--format", fmt, "-q", "--no-html"]))[1]
                shutil.rmtree(out)
        print("  clips done", file=sys.stderr)
    load.append(os.getloadavg()[0])
    proto, ours = (statistics.median(jobs[k]) for k in ("prototype", "deftransfer"))
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, one BLAS thread; "
          f"default install ({parts['backend']}); load {load[0]:.1f} -> {load[1]:.1f}; CPU "
          "time\n")
    rows = [("horse -> camel whole job, 10 poses, OBJ out, no pages (median of "
             f"{args.rounds}, interleaved)", f"{proto:.2f} s", f"{ours:.2f} s",
             f"{ours / proto:.2f}"),
            ("reading the meshes and 10 poses", "", f"{parts['reading']:.2f} s", ""),
            ("correspondence (in process)", f"{parts['prototype correspondence']:.2f} s",
             f"{parts['correspondence']:.2f} s",
             f"{parts['correspondence'] / parts['prototype correspondence']:.2f}"),
            ("transfer's factorisation", "", f"{parts['factorisation']:.2f} s", ""),
            (f"a pose in process ({args.frames} clip poses)", "",
             f"{1e3 * parts['per pose']:.1f} ms", "")]
    for fmt in formats:
        whole, extra = cli[args.frames, fmt], cli[args.frames, fmt] - cli[1, fmt]
        rows.append((f"a pose through the CLI, {fmt} ({args.frames} frames: whole process; "
                     "beyond a 1-frame run)", "", f"{1e3 * whole / args.frames:.1f} ms; "
                     f"{1e3 * extra / (args.frames - 1):.1f} ms", ""))
    if "per shape" in parts:
        rows += [(f"blendshapes on the ICT head ({parts['head']}): factorisation", "",
                  f"{parts['head factorisation']:.2f} s", ""),
                 ("blendshapes: a shape", "", f"{1e3 * parts['per shape']:.1f} ms", "")]
    print("| | prototype | deftransfer | ratio |\n|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--solvers", default=None,
                        help="comma-separated backends (default cvxopt,splu,cholmod, those "
                        "installed); with --scale also auto-fast (auto without scikit-sparse) "
                        "and auto-default-install (nor cvxopt), the default")
    parser.add_argument("--scale", action="store_true",
                        help="the scan-sized cases (subdivided horse and camel) instead")
    parser.add_argument("--cases", default="1,2,3,4",
                        help="--scale cases: 1 16.8k->43.8k, 2 16.8k->175k, 3 16.8k->701k, "
                        "4 269k->43.8k triangles")
    parser.add_argument("--timeout", type=float, default=600,
                        help="--scale: seconds before a step is stopped (default 600)")
    parser.add_argument("--face", action="store_true",
                        help="the ICT blendshapes onto another face (scripts/face_case.py)")
    parser.add_argument("--horse", action="store_true",
                        help="the horse onto itself re-meshed, and back (scripts/horse_case.py)")
    parser.add_argument("--pair-weights", default="count",
                        help="comma-separated pair_weight settings to transfer with (count, "
                        "area; default count)")
    parser.add_argument("--batch", action="store_true",
                        help="deftransfer batch of 2 targets x 4 clips on 1 and 2 workers")
    parser.add_argument("--frames", type=int, default=100,
                        help="--batch, --table: frames per clip (default 100)")
    parser.add_argument("--html", action="store_true", help="also time the HTML pages")
    parser.add_argument("--pose-stages", action="store_true",
                        help="split the in-process transfer of a pose into its stages")
    parser.add_argument("--pose-batch", type=int, default=64,
                        help="--pose-stages: poses per transfer_many call (default 64)")
    parser.add_argument("--rounds", type=int, default=3,
                        help="--pose-stages: rounds, the best reported; --table: whole-job "
                        "rounds, the median reported (default 3)")
    parser.add_argument("--against", type=Path,
                        help="--pose-stages: also measure this checkout's deftransfer, "
                        "interleaved (a folder holding deftransfer/)")
    parser.add_argument("--table", action="store_true",
                        help="issue 29's table: the whole job beside the prototype, its parts, "
                        "a clip per format through the CLI, a blendshape set")
    parser.add_argument("--formats", default="pc2,mdd,npz,glb,obj",
                        help="--table: the clip's formats (default pc2,mdd,npz,glb,obj)")
    parser.add_argument("--shapes", type=int, default=52,
                        help="--table: blendshapes on the ICT head (default 52)")
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--only", help="run only datasets whose name contains this")
    parser.add_argument("--repeat", type=int, default=3,
                        help="whole jobs per dataset; the best time is reported (default 3)")
    args = parser.parse_args()
    if args.table:
        return table_main(args)
    if args.pose_stages:
        return pose_stages_main(args)
    if args.batch:
        return batch_main(args)
    if args.scale:
        args.solvers = args.solvers or "auto-fast,auto-default-install"
        return scale_main(args)
    # In-process stages: real backends only, those installed.
    args.solvers = ",".join(s for s in (args.solvers or "cvxopt,splu,cholmod").split(",")
                            if s not in INSTALLS and backend_available(s))
    args.pair_weights = tuple(w.strip() for w in args.pair_weights.split(",") if w.strip())
    for weight in args.pair_weights:  # a bad name fails here, not after a run
        Settings(pair_weight=weight)
    if args.face:
        return face_main(args)
    if args.horse:
        return horse_main(args)
    solvers = args.solvers.split(",")
    rows = []
    for name, config, scale in datasets(args.data):
        if args.only and args.only not in name:
            continue
        for solver in solvers:
            rows.append(bench(name, config, scale, solver, html=args.html, repeat=args.repeat,
                              pair_weights=args.pair_weights))
            print(f"  {name} ({solver}) done", file=sys.stderr)
    cols = ["dataset", "solver", "size", "load", "correspondence", "matching", "factorisation",
            "per pose", "write per pose", "whole job", "peak RSS",
            *(error_column(w, args.pair_weights) for w in args.pair_weights)]
    if args.html:
        at = cols.index("peak RSS") + 1
        cols[at:at] = ["whole job + HTML", "output MB"]
    units = {"per pose": 1e3, "write per pose": 1e3}

    def cell(row, c):
        v = row.get(c, "")
        if isinstance(v, float):
            if c in units:
                return f"{v * units[c]:.1f} ms"
            if c == "peak RSS":
                return f"{v:.0f} MiB"
            if c == "output MB":
                return f"{v:.1f} MB"
            return f"{v:.2f} s"
        return str(v)

    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, one BLAS thread")
    print("error: distance to the config's target poses (mean RMS / mean max / max, % of bbox "
          "diagonal)\n")
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for row in rows:
        print("| " + " | ".join(cell(row, c) for c in cols) + " |")


if __name__ == "__main__":
    main()
