"""How often the outlier check warns on good marker files, and how often it catches a wrong pair.

    python scripts/outlier_rates.py [--data ../shared/data] [--draws 1000]
                                    [--sizes 6,7,8,9,10,12,15,20,30,40] [--only NAME]

The check (:func:`deftransfer.diagnostics.marker_fit`) calls a pair an outlier when its
rest-pose residual is beyond the others' by the bound in ``deftransfer/settings.py``.
For every good marker file (the demo's; cat -> dog, both files; cat -> lion; horse ->
camel, both files; the ICT head's 68 landmarks, the same vertex on both, from the
neutral head to identity008 and from identity009 to identity010), ``--draws`` seeded
random subsets of each size:

- *false*: subsets as they are that get an outlier (a good file that warns; the left-
  right check, which can take a pair from the outliers, is left out: an upper bound);
- *caught*: the same subsets with one pair's target moved to a random vertex (a click on
  a wrong spot: the mistake scripts/marker_mistakes.py makes), counted when that vertex
  is farther than 30 % of the target's size from the right one (nearer wrong spots are
  often as good a fit); *any*: the same over every wrong vertex.

The last rows are over all files. Set the bound so that *false* stays under 1 in 1000
on every file and size.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from deftransfer import diagnostics, settings  # noqa: E402
from deftransfer.geometry import surface_size  # noqa: E402
from deftransfer.io import read_markers, read_obj  # noqa: E402

#: A wrong target vertex counts as caught-or-missed when it is this far from the right one.
FAR = 0.3


def marker_files(data: Path) -> dict[str, tuple[Path, Path, Path | np.ndarray]]:
    demo = ROOT / "deftransfer" / "demo"
    low, su, ict = data / "lowpoly", data / "sumner", data / "ict-head"
    out = {
        "demo": (demo / "source.obj", demo / "target.obj", demo / "markers.yml"),
        "cat-dog": (low / "cat/cat_reference.obj", low / "dog/dog_reference.obj",
                    low / "markers-cat-dog.yml"),
        "cat-dog (txt)": (low / "cat/cat_reference.obj", low / "dog/dog_reference.obj",
                          low / "markers.txt"),
        "cat-lion": (su / "cat-poses/cat-reference.obj", su / "lion-poses/lion-reference.obj",
                     su / "markers-cat-lion.yml"),
        "horse-camel": (su / "horse-poses/horse-reference.obj",
                        su / "camel-poses/camel-reference.obj", su / "markers-horse-camel.yml"),
        "horse-camel (cons)": (su / "horse-poses/horse-reference.obj",
                               su / "camel-poses/camel-reference.obj", su / "horse-camel.cons"),
    }
    out = {k: v for k, v in out.items() if all(p.is_file() for p in v)}
    if (ict / "vertex_indices.json").is_file():
        landmarks = np.array(json.loads((ict / "vertex_indices.json").read_text())
                             ["idx_to_landmark_verts"])
        M = np.stack([landmarks, landmarks], axis=1)
        for name, s, t in (("ICT neutral-identity008", "generic_neutral_mesh", "identity008"),
                           ("ICT identity009-identity010", "identity009", "identity010")):
            if (ict / f"{s}.obj").is_file() and (ict / f"{t}.obj").is_file():
                out[name] = (ict / f"{s}.obj", ict / f"{t}.obj", M)
    return out


def rates(src, tgt, M: np.ndarray, sizes: list[int], draws: int, seed: int = 0) -> dict:
    """Per size: draws, false alarms, far wrong pairs made / caught, any wrong / caught."""
    size = surface_size(tgt.V, tgt.F)
    rng = np.random.default_rng(seed)
    out = {}
    for k in [k for k in sizes if k <= len(M)]:
        c = np.zeros(5, np.int64)
        for _ in range(draws):
            S = M[rng.choice(len(M), k, replace=False)]
            fit = diagnostics.marker_fit(V_source=src.V, V_target=tgt.V, markers=S, size=size)
            c[0] += 1
            c[1] += fit is not None and len(fit.outliers) > 0
            W = S.copy()
            j = rng.integers(k)
            W[j, 1] = rng.integers(len(tgt.V))
            fit = diagnostics.marker_fit(V_source=src.V, V_target=tgt.V, markers=W, size=size)
            caught = fit is not None and j in fit.outliers
            far = np.linalg.norm(tgt.V[W[j, 1]] - tgt.V[S[j, 1]]) > FAR * size
            c[2:] += [far, far and caught, caught]
        out[k] = c
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    parser.add_argument("--draws", type=int, default=1000)
    parser.add_argument("--sizes", default="6,7,8,9,10,12,15,20,30,40")
    parser.add_argument("--only", default="")
    args = parser.parse_args()
    data = Path(args.data)
    if not data.is_dir():
        data = Path("/work/shared/data")
    sizes = [int(k) for k in args.sizes.split(",")]
    files = {k: v for k, v in marker_files(data).items() if args.only in k}

    def pct(a, b):
        return f"{100 * a / b:.1f} %" if b else "-"

    print(f"OUTLIER_MAD {settings.OUTLIER_MAD}, OUTLIER_RATIO {settings.OUTLIER_RATIO}, "
          f"OUTLIER_RATIO_SPREAD {settings.OUTLIER_RATIO_SPREAD}, {args.draws} draws per size")
    print("| file | pairs | false (good subsets that warn) | far wrong pair caught | "
          "any wrong pair caught |")
    print("|---|---|---|---|---|")
    total: dict[int, np.ndarray] = {}
    for name, (s, t, m) in files.items():
        src, tgt = read_obj(s), read_obj(t)
        M = m if isinstance(m, np.ndarray) else read_markers(m)
        for k, c in rates(src, tgt, M, sizes, args.draws).items():
            total[k] = total.get(k, 0) + c
            print(f"| {name} | {k} | {c[1]} of {c[0]} | {pct(c[3], c[2])} | "
                  f"{pct(c[4], c[0])} |", flush=True)
    for k, c in sorted(total.items()):
        print(f"| all files | {k} | {c[1]} of {c[0]} ({pct(c[1], c[0])}) | {pct(c[3], c[2])} | "
              f"{pct(c[4], c[0])} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
