"""The default install is permissively licensed: no GPL code comes with ``pip install deftransfer``.

The dependency closure is read from ``pyproject.toml`` (deftransfer's own requirements,
without extras) and then from the installed distributions' metadata, recursively,
skipping requirements whose markers do not apply here. Each distribution's licence is
its ``License-Expression``, else its ``License ::`` classifiers, else the opening of its
``License`` field (often the whole licence text: the project's own grant comes first, the
notices of bundled code, such as SciPy's GCC runtime, after it).
"""

from __future__ import annotations

import importlib.metadata as md
import re

import pytest
from helpers import ROOT

packaging_requirements = pytest.importorskip("packaging.requirements")
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    tomllib = pytest.importorskip("tomli")

#: Licences a default dependency may have (SPDX names and classifier words).
PERMISSIVE = re.compile(
    r"\b(MIT|BSD|0BSD|BSD-[23]-Clause|Apache|Apache-2\.0|Apache Software License|PSF|"
    r"Python Software Foundation|PSF-2\.0|ISC|Zlib|CC0-1\.0|Unlicense)\b")
#: Copyleft licences; none may be in the default install (LGPL only from a wheel that
#: loads it dynamically, and there is none).
COPYLEFT = re.compile(r"\b(A?GPL|LGPL|GNU (Lesser |Affero )?General Public)", re.IGNORECASE)
#: Licences outside :data:`PERMISSIVE` that were reviewed, with the reason they are fine
#: (docs/development.md, "Data and licenses").
#: How much of a ``License`` field holding a whole licence text is its own grant.
OPENING = 1500
REVIEWED = {
    # tqdm's own files are MPL-2.0 (file-level copyleft: they stay MPL and their source
    # available; nothing is asked of code that uses or ships them unmodified), the rest MIT.
    "tqdm": "MPL-2.0 AND MIT",
}


def default_requirements() -> list:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return [packaging_requirements.Requirement(r) for r in project["dependencies"]]


def applies(requirement) -> bool:
    return requirement.marker is None or requirement.marker.evaluate({"extra": ""})


def closure() -> dict[str, md.Distribution]:
    """Distribution name -> installed distribution, for the default install's closure."""
    found: dict[str, md.Distribution] = {}
    todo = [r for r in default_requirements() if applies(r)]
    while todo:
        requirement = todo.pop()
        key = re.sub(r"[-_.]+", "-", requirement.name).lower()
        if key in found:
            continue
        try:
            dist = md.distribution(requirement.name)
        except md.PackageNotFoundError:
            pytest.fail(f"{requirement.name}: a default dependency that is not installed; "
                        "pip install -e . first")
        found[key] = dist
        todo += [r for r in map(packaging_requirements.Requirement, dist.requires or [])
                 if applies(r)]
    return found


def licence(dist: md.Distribution) -> str:
    meta = dist.metadata
    if meta.get("License-Expression"):
        return meta["License-Expression"]
    classifiers = [c.split(" :: ")[-1] for c in meta.get_all("Classifier") or []
                   if c.startswith("License ::")]
    if classifiers:
        return "; ".join(classifiers)
    return (meta.get("License") or "").strip()[:OPENING]


def test_the_licence_reader_sees_copyleft():
    assert COPYLEFT.search("GPL-3.0-or-later") and COPYLEFT.search("LGPL-2.1")
    assert COPYLEFT.search("GNU General Public License v3 (GPLv3)")
    assert not COPYLEFT.search("MIT AND Apache-2.0") and PERMISSIVE.search("BSD License")
    try:  # the reason for the test: cvxopt's metadata has only its licence text
        cvxopt = md.distribution("cvxopt")
    except md.PackageNotFoundError:
        return
    assert COPYLEFT.search(licence(cvxopt)), licence(cvxopt)[:200]


def test_cvxopt_is_an_extra_not_a_default_dependency():
    names = {r.name for r in default_requirements()}
    assert "cvxopt" not in names
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert any(r.startswith("cvxopt") for r in extras["fast"])


def test_no_gpl_in_the_default_install():
    dists = closure()
    assert {"numpy", "scipy", "pyyaml", "tqdm", "plotly"} <= set(dists)
    copyleft = {name: licence(d) for name, d in dists.items() if COPYLEFT.search(licence(d))}
    assert not copyleft, f"GPL-family licences in the default install: {copyleft}"


def test_every_default_dependency_has_a_permissive_or_reviewed_licence():
    unknown = {}
    for name, dist in closure().items():
        text = licence(dist)
        if REVIEWED.get(name) == text:
            continue
        if not text or not PERMISSIVE.search(text) or COPYLEFT.search(text):
            unknown[name] = text
    assert not unknown, ("default dependencies whose licence is not known to be permissive "
                         f"(review it and add it to REVIEWED, or drop the dependency): {unknown}")
