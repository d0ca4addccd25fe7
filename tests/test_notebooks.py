"""Each notebook executes top to bottom (notebook 02 in its quick setting,
CORS_NB_QUICK=1), in memory, and prints the numbers
it is about: Table II and the Appendix B-C returns in 01, the fresh-twin
loss gaps read from results/fig4 in 02, the CoRS-vs-DHC tables from results/
in 03 (shown as Markdown; their text is compared). Nothing is written into
the repository (checked with git status).

The notebooks are stored executed, so a reader sees every table and figure
without running anything; the fresh execution must print what is stored
(every cell of 01 and 03; in 02 the cells that the quick setting does not
change) and draw as many figures."""
import csv
import re
import subprocess

import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient

from conftest import ROOT

NOTEBOOKS = ["01_worked_examples.ipynb", "02_instability_and_loss.ipynb", "03_results.ipynb",
             "04_cooperation.ipynb"]


def git_status() -> str:
    try:
        return subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                              capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return ""


@pytest.fixture(scope="module")
def outputs():
    """{notebook name: all its text outputs, joined}, each run once."""
    cache = {}

    def run(name):
        if name not in cache:
            # executed in memory from notebooks/ (the notebook file itself is never written back)
            nb = nbformat.read(ROOT / "notebooks" / name, as_version=4)
            NotebookClient(nb, timeout=300, kernel_name="python3",
                           resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
            errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
                      if o.get("output_type") == "error"]
            assert not errors, errors
            cache[name] = nb
        return "\n".join("\n".join(texts) for texts, _ in cell_outputs(cache[name], False))

    run.notebooks = cache
    return run


def cell_outputs(nb, drop_timing: bool = True) -> list:
    """Per code cell: (its printed lines and the text of its Markdown tables,
    its figure count). With `drop_timing`, lines that report a run time are
    left out: they differ from run to run."""
    cells = []
    for c in nb.cells:
        if c.cell_type != "code":
            continue
        texts, figures = [], 0
        for o in c.get("outputs", []):
            if o.get("output_type") == "stream" and o.get("name") == "stdout":
                texts.append(o["text"])
            elif "image/png" in o.get("data", {}):
                figures += 1
            elif "text/markdown" in o.get("data", {}):          # a table shown with IPython's Markdown
                texts.append(o["data"]["text/markdown"])
            elif "text/plain" in o.get("data", {}) and "<Figure" not in o["data"]["text/plain"]:
                texts.append(o["data"]["text/plain"])
        kept = [line for line in "\n".join(texts).splitlines() if line.strip()]  # chunking
        cells.append(([line for line in kept if not (drop_timing and TIMING.search(line))],
                      figures))
    return cells


QUICK_NAMES = re.compile(r"\b(QUICK|STATES|SAMPLES|RUN_LIVE|LIVE_UPDATES|started)\b")
TIMING = re.compile(r"run time|live run|\d+(\.\d+)? ?s\b.*(wall|elapsed)|\[\d+ s\]")


@pytest.mark.parametrize("name, cells", [(NOTEBOOKS[0], None), (NOTEBOOKS[1], "quick-proof"),
                                         (NOTEBOOKS[2], None), (NOTEBOOKS[3], None)])
def test_stored_outputs_are_what_the_code_prints(name, cells, outputs):
    outputs(name)
    fresh = cell_outputs(outputs.notebooks[name])
    stored = cell_outputs(nbformat.read(ROOT / "notebooks" / name, as_version=4))
    assert len(fresh) == len(stored)
    assert sum(f for _, f in stored) > 0, f"{name} is stored without its figures"
    code = [c.source for c in nbformat.read(ROOT / "notebooks" / name, as_version=4).cells
            if c.cell_type == "code"]
    for k, ((text, figures), (text0, figures0)) in enumerate(zip(fresh, stored)):
        if cells == "quick-proof":
            if QUICK_NAMES.search(code[k]):
                continue               # 02's quick setting changes these cells' numbers ...
            text, text0 = ([line for line in t if "estimate" not in line] for t in (text, text0))
            # ... and part 1's estimate, which later cells quote
        assert text == text0, f"{name} cell {k}: printed output differs from the stored one"
        assert figures == figures0, f"{name} cell {k}: {figures} figures, {figures0} stored"


@pytest.fixture(autouse=True)
def quick(monkeypatch):
    monkeypatch.setenv("CORS_NB_QUICK", "1")
    monkeypatch.delenv("MPLBACKEND", raising=False)     # the kernel's inline figures, as stored


def test_01_prints_the_papers_worked_numbers(outputs):
    before = git_status()
    text = outputs(NOTEBOOKS[0])
    assert git_status() == before
    # Table II: r^2 for A1's Right and Up, max r^2 and Eq. 4 (computed rows match the paper's)
    assert "-0.300  -0.300  -0.075  -0.070  -0.075 |  -0.070 |     -0.0700 |   -0.140   <- computed" in text
    assert "-0.300  -0.300  -0.075  -0.300  -0.075 |  -0.075 |     -0.0725 |   -0.145   <- computed" in text
    # Appendix B-A: the average term moves with A2's action, the max term does not
    assert "average term -0.070   max term -0.070" in text and "average term -0.500   max term -0.070" in text
    # Appendix B-C: same own return, the shaped returns of tau_1 and tau_2
    assert "own return -0.2100   shaped return -0.2100" in text
    assert "own return -0.2100   shaped return -0.2475" in text
    # Theorem 1 on the corridor: a clash at alpha = 0, none at 1/2 (the step aside alone is greedy)
    assert "down, left      left            down+left                                         17 of 19" in text
    assert "   0.5  down            left            down+left                                         19 of 19" in text


def test_02_prints_the_stored_twin_gaps(outputs):
    before = git_status()
    text = outputs(NOTEBOOKS[1])
    assert git_status() == before
    gaps = []
    for path in sorted((ROOT / "results" / "fig4").glob("twins_fresh_a0.5_s*.csv")):
        rows = list(csv.DictReader(path.open()))
        last = rows[len(rows) * 2 // 3:]
        gaps.append(np.mean([float(r["average_loss"]) - float(r["max_loss"]) for r in last]))
    assert len(gaps) == 3
    line = next(l for l in text.splitlines() if l.startswith("TD loss as trained"))
    assert "gap per seed " + " ".join(f"{g:.4f}" for g in gaps) in line
    assert line.endswith("higher (shown)")
    # part 1: Eq. 5's spread is zero under every behaviour of the others
    spread = [l for l in text.splitlines() if l.startswith("max-neighbour (Eq. 5)")]
    assert len(spread) == 4 and all(l.split()[-4:-2] == ["0.0000", "0.0000"] for l in spread)
    assert "of the logged updates; live run" in text


def test_03_prints_the_results_tables(outputs):
    before = git_status()
    text = outputs(NOTEBOOKS[2])
    assert git_status() == before
    rows = {(r["arm"], r["seed"], r["agents"]): r
            for r in csv.DictReader((ROOT / "results" / "cors_vs_dhc.csv").open())}
    dhc = rows["none", "0", "4"]
    assert f"| DHC | 0 | {100 * float(dhc['success']):.0f} [" in text
    assert "| 4 | +17.8 +- 13.8; 2 vs 10 |" in text          # the paired row the docs quote
    assert "DHC       steps 256, solved False" in text        # the GIF's instance: DHC gridlocks ...
    # ... CoRS-DHC solves it in 81 steps: the cell plays float32 on every CPU (83 under the
    # bf16 encoder it was trained with; docs/differences.md 30)
    assert "CoRS-DHC  steps 81, solved True" in text


def test_04_prints_the_benchmark_references(outputs):
    before = git_status()
    text = outputs(NOTEBOOKS[3])
    assert git_status() == before
    # the greedy follower deadlocks on both corridors; on bay agent 0 must give way, always
    assert "| bay | 2 | 0.0 % | 67.5 % (26.1 steps) | 7.91 | 200 / 0 / 0 |" in text
    assert "| pocket | 2 | 0.0 % | 85.0 % (18.5 steps) | 8.92 | 73 / 66 / 61 |" in text
    assert "| rand12 | 6 | 8.5 % | 89.0 % (22.8 steps) | ≥ 16.20 | – |" in text
    # on bay, Eq. 5 scores agent 1's best reply: blocking is cheap; Eq. 2 its actual collision
    assert ("| stay | push right | +0.000 | -0.500 | -0.075 | +0.0000 / +0.0000 | "
            "-0.0838 / -0.0126 | -0.2500 / -0.0375 |") in text
    assert "| up | wait | -0.075 | -0.075 | -0.070 | -0.0750 / -0.0750 | -0.0750 / -0.0742 |" in text
    # the mixture comparison, read at ten paired seeds (results/coop/): by the stated rule
    assert ("primary comparison (max0.1675 - none, seeds 0,1,2,3,4,5,6,7,8,9): +2.4 points, "
            "95 % interval [-4.1, +8.9], sign-flip p = 0.551, half-width 6.5 points: "
            "**no difference this design can detect**") in text
    assert "| none | 2 | 42.5 % | 42.1 % (4) | -0.4 ± 2.7 | yes | 399 of 1400 |" in text  # fresh
    # its secondary arms at ten seeds: max0.5 leans positive, average0.1675 no lean, average0.5 worse
    assert "| max0.5 | mean_success | 10 | +0.085 | [-0.024, +0.194] | 0.119 |" in text
    assert "| average0.1675 | mean_success | 10 | -0.011 | [-0.046, +0.024] | 0.498 |" in text
    assert "| average0.5 | mean_success | 10 | -0.089 | [-0.164, -0.013] | 0.027 |" in text
    # the bay study's ten paired seeds (results/coop/bay/): Eq. 5 at alpha 0.5 against none
    assert "| max0.5 | none | 10 | +77.0 | [+54.8, +99.3] | 0.002 |" in text
    assert "| max0.1675 | none | 10 | +11.1 | [-4.9, +27.2] | 0.250 |" in text       # the paper's alpha
    assert "| average0.5 | none | 10 | +8.8 | [-12.4, +29.9] | 0.375 |" in text      # Eq. 2
    # pocket (results/coop/pocket/): blocking costs both under plain rewards, yet Eq. 5 helps
    assert ("| stay | wait | -0.075 | -0.075 | -0.075 | -0.0750 / -0.0750 | -0.0750 / -0.0750 | "
            "-0.0750 / -0.0750 |") in text                # bay's stand was +0.000
    assert ("| up | push left | -0.075 | -0.070 | -0.070 | -0.0750 / -0.0750 | -0.0742 / -0.0742 | "
            "-0.0725 / -0.0725 |") in text                # pocket's table: only it has this row
    assert "| max0.5 | none | 10 | +57.0 | [+25.5, +88.4] | 0.008 |" in text
    assert "| max0.1675 | none | 10 | +29.3 | [+0.6, +58.1] | 0.047 |" in text       # the paper's alpha
    assert "| average0.5 | none | 10 | +11.2 | [-21.6, +44.0] | 0.500 |" in text
    # door (results/coop/door/): plain rewards already learn it; the term changes nothing
    assert "| left | push left | -0.075 | -0.070 | -0.070 |" in text      # door's table
    assert ("| left | wait | -0.075 | -0.075 | -0.070 | -0.0750 / -0.0750 | -0.0750 / -0.0742 | "
            "-0.0750 / -0.0725 |") in text
    assert "| max0.5 | none | 10 | -0.5 | [-3.4, +2.4] | 0.758 |" in text
    # the bay episode: the pilot's plain-reward arm blocks, its Eq. 5 arm gives way like PIBT
    assert "α = 0 (none): not solved; agent 0 enters the bay: no" in text
    assert "α = 0.5 (Eq. 5): solved in 9 steps; agent 0 enters the bay: yes, at t = 3" in text
    assert "PIBT (centralised): solved in 9 steps; agent 0 enters the bay: yes, at t = 4" in text
    # the dose curve (results/coop/bay/max{alpha}_s0-4): on from 0.35 (a lead), 0.9 as good as 0.5
    assert "| max0.35 | none | +47.5 | [+0.7, +94.3] | 0.125 |" in text
    assert "| max0.9 | max0.5 | +0.0 | [+0.0, +0.0] | 1.000 |" in text
    # the second start (results/coop/second_start/): Eq. 5 learns bay again, plain rewards too
    assert ("second start, max0.5 - none, seeds 0-4): +53.5 points [-9.3, +100.0]*, sign-flip "
            "p 0.250: **not seen from this start**") in text
    # bay_sym (results/coop/bay_sym/): Eq. 5 ahead on the turned corridors, bay's own fell
    assert "| primary | 9.5 | 50.5 | +41.0 [+20.4, +61.6] p 0.004 |" in text
    assert "| test | 16.4 | -10.1 [-32.0, +11.9] p 0.500 | 93.5 | -70.5 [-99.7, -41.2] p 0.004 |" in text
