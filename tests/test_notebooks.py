"""The analysis notebooks: stored without outputs, and each one runs end to end on short simulations.

Every notebook runs the way ``analysis/make_figures.py`` (the README's one
command) runs it: in a fresh Jupyter kernel through nbclient, with its
parameters injected after its ``parameters`` cell as papermill does (a few
simulated seconds, results and figures in temporary directories). The sweep
notebook runs on tiny sweeps in ``tests/test_studies.py``.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import nbformat
import pytest

from cosim.io.results import read_attrs
from tests.conftest import CONFIGS, ROOT

ANALYSIS = ROOT / "analysis"
NOTEBOOKS = sorted(ANALYSIS.glob("*.ipynb"))
RUN_NOTEBOOKS = [nb for nb in NOTEBOOKS if nb.stem != "interference_studies"]
DURATION_S = 4.0  # long enough for take-off, sync and the first swarming steps
PCO_N9 = CONFIGS / "paper" / "pco_n9.toml"  # the cheapest shipped config: its runs take milliseconds


def make_figures() -> ModuleType:
    """``analysis/make_figures.py`` as a module (it is a script, not part of the package)."""
    spec = importlib.util.spec_from_file_location("make_figures", ANALYSIS / "make_figures.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def kernel() -> Iterator[str]:
    """A kernelspec for this interpreter, whatever kernels the machine has installed."""
    with make_figures().this_interpreter_as_kernel() as name:
        yield name


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One results directory for every notebook: runs of the same config and duration are made once."""
    return tmp_path_factory.mktemp("results")


def test_there_are_notebooks() -> None:
    assert {nb.stem for nb in NOTEBOOKS} >= {"drone_sync", "swarm_paths", "mean_distance", "radio",
                                            "pulse_coupled", "swarmalators"}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_stored_thin_and_without_outputs(path: Path) -> None:
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    assert "parameters" in code[0].metadata.get("tags", []), "the first code cell must be tagged parameters"
    assert "duration_s" in code[0].source and "results_dir" in code[0].source
    for cell in code:
        assert cell.outputs == [] and cell.execution_count is None, "strip outputs before committing"
        magic = [line for line in cell.source.splitlines() if line.lstrip().startswith(("%", "!"))]
        assert not magic, f"no IPython magics or shell escapes: {magic}"


@pytest.mark.slow
@pytest.mark.parametrize("path", RUN_NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_in_a_fresh_kernel_and_writes_its_figures(path: Path, tmp_path: Path, results_dir: Path,
                                                                 kernel: str) -> None:
    figures = tmp_path / "figures"
    executed = tmp_path / path.name
    missing = make_figures().run_notebook(path, {"results_dir": str(results_dir), "figures_dir": str(figures),
                                                 "duration_s": DURATION_S}, kernel, executed)
    written = sorted(p.name for p in figures.glob("*.png"))
    assert written, f"{path.name} wrote no figure"
    assert all(name.startswith(path.stem) for name in written), written
    assert missing == []
    injected = [c for c in nbformat.read(executed, as_version=4).cells if "injected-parameters" in c.metadata.get(
        "tags", [])]
    assert len(injected) == 1 and f"duration_s = {DURATION_S!r}" in injected[0].source


def test_a_notebook_without_a_parameters_cell_is_refused() -> None:
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("x = 1")])
    with pytest.raises(ValueError, match="parameters"):
        make_figures().inject(nb, {"x": 2})


def test_the_gallery_lists_each_notebooks_figures_as_small_copies(tmp_path: Path) -> None:
    from PIL import Image

    figures = tmp_path / "figures"
    figures.mkdir()
    Image.new("RGB", (2400, 1200), "white").save(figures / "radio_raster.png")
    note = make_figures().write_gallery([figures / "radio_raster.png"], NOTEBOOKS, tmp_path / "docs")
    page = (tmp_path / "docs" / "figures.md").read_text()
    assert "\n## " in page and "![radio_raster](figures/radio_raster.png)" in page
    with Image.open(tmp_path / "docs" / "figures" / "radio_raster.png") as small:
        assert small.size == (900, 450)
    assert "1 of 1 figures" in note


def test_ensure_result_reuses_a_result_only_for_the_same_resolved_config(tmp_path: Path) -> None:
    ensure_result = make_figures().ensure_result
    path = ensure_result(PCO_N9, tmp_path, duration_s=1.0)
    assert read_attrs(path)["duration_s"] == 1.0
    made = path.stat().st_mtime_ns
    assert ensure_result(PCO_N9, tmp_path, duration_s=1.0) == path
    assert path.stat().st_mtime_ns == made  # reused, not run again
    ensure_result(PCO_N9, tmp_path, duration_s=1.5)
    assert read_attrs(path)["duration_s"] == 1.5
    renamed = ensure_result(PCO_N9, tmp_path, duration_s=1.0, sets=["name=other"])
    assert renamed == tmp_path / "other.h5" and renamed.is_file()
