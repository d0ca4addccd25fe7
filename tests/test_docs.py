"""Guards for the front door (issue 39), so that neither the README nor the lab record
grows back into one long log: the README's word cap, every study page's three opening
lines, every relative link and every index row, the code map's line counts, the
quick-start commands' flags, and train.py's one-screen --help. All in milliseconds."""
import dataclasses
import json
import re
import shlex
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # `python tests/test_docs.py`

import config
import evaluate
import train as T
from conftest import ROOT

README_WORDS = 1800
STUDIES = ROOT / "docs" / "experiments"
NOT_STUDIES = {"README.md", "log.md"}
OPENING = ("**Question.** ", "**Answer.** ", "**Reproduce.** ")


def pages():
    return sorted(p for p in STUDIES.glob("*.md") if p.name not in NOT_STUDIES)


def markdown_files():
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted(STUDIES.glob("*.md"))]


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to '-'."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(path) -> set:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return {slug(m[1]) for m in re.finditer(r"^#+ (.+)$", text, re.M)}


def test_the_readme_is_read_in_five_minutes():
    words = len((ROOT / "README.md").read_text().split())
    assert words <= README_WORDS, f"README.md has {words} words, the cap is {README_WORDS}"


def test_the_readme_bullets_of_what_reproduces_are_short_and_link_a_study():
    text = (ROOT / "README.md").read_text()
    section = text.split("## What reproduces and what does not")[1].split("\n## ")[0]
    bullets = re.split(r"\n- ", section)[1:]
    assert 1 <= len(bullets) <= 6
    for bullet in bullets:
        assert len(bullet.split()) <= 60, bullet[:60]
        assert re.search(r"\]\(docs/experiments/[\w-]+\.md\)\s*$", bullet.strip()), bullet[:60]


@pytest.mark.parametrize("page", pages(), ids=lambda p: p.name)
def test_every_study_page_opens_with_its_question_answer_and_commands(page):
    lines = [line for line in page.read_text().splitlines() if line.strip()]
    assert lines[0].startswith("# "), f"{page.name} has no title"
    for line, label in zip(lines[1:4], OPENING):
        assert line.startswith(label), f"{page.name}: {line[:40]!r} should open with {label!r}"
    assert "`python" in lines[3], f"{page.name}: its Reproduce line names no command"


GROUPS = {
    "The paper's claims, computed exactly": ("loss_figure", "theorem1"),
    "The paper's recipe at 40×40, on a CPU": (
        "default_run", "shipped_policy", "ablation", "crowds", "expert", "cors_vs_dhc",
        "alpha_search", "speed"),
    "The cooperation benchmark: pure IQL where someone must give way": (
        "benchmark", "first_rung", "second_rung", "pilots", "mixture", "bay", "pocket", "door",
        "near_control", "bay_dose", "bay_sym", "second_start"),
    "Elsewhere: MovingAI maps, POGEMA's metrics, PettingZoo": ("movingai",),
}
"""the index's sections, each study page in one of them, in reading order"""


def opening(page) -> dict:
    lines = [line for line in page.read_text().splitlines() if line.strip()]
    out = dict(title=lines[0][2:].strip())
    for line, label in zip(lines[1:4], OPENING):
        out[label.strip("*. ").lower()] = line[len(label):].strip()
    return out


def index_text() -> str:
    """docs/experiments/README.md, made from each page's title and its three opening lines
    (`python tests/test_docs.py` writes it)."""
    out = ["# The studies", "",
           "One page per study; each opens with its question, its answer (with its number and "
           "its status) and the commands that reproduce it. The dated record of every run, "
           "with the § numbers the code cites, is [log.md](log.md). Statuses: *finding* (a "
           "difference with its rule stated before the runs), *measured null*, *lead* "
           "(uncorrected), *reproduces* / *does not reproduce* (the paper), *in progress*.", ""]
    for group, names in GROUPS.items():
        out += [f"## {group}", "", "| study | question | answer | reproduce |", "|---|---|---|---|"]
        for name in names:
            o = opening(STUDIES / f"{name}.md")
            command = re.search(r"`(python[^`]*)`", o["reproduce"])
            cells = [f"[{name}]({name}.md)", o["question"], o["answer"],
                     f"`{command[1]}`" if command else ""]
            out.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        out.append("")
    return "\n".join(out)


def test_the_index_has_a_row_per_study_and_every_row_a_page():
    grouped = [name for names in GROUPS.values() for name in names]
    assert sorted(grouped) == sorted(p.stem for p in pages()), "a page outside the index's groups"
    assert (STUDIES / "README.md").read_text() == index_text(), \
        "docs/experiments/README.md is stale: python tests/test_docs.py rewrites it"


@pytest.mark.parametrize("doc", markdown_files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves(doc):
    text = re.sub(r"```.*?```", "", doc.read_text(), flags=re.S)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        resolved = (doc.parent / path).resolve() if path else doc
        assert resolved.exists(), f"{doc.name}: {target} does not exist"
        if anchor and resolved.suffix == ".md":
            assert anchor in anchors(resolved), f"{doc.name}: no heading #{anchor} in {path}"


def test_references_to_the_lab_record_name_a_page_that_exists():
    """No reference to the old lab record (docs/experiments, then .md) is left, every study
    page a file names exists, and a '§N' in code, tests and notebooks says whose it is."""
    files = [p for p in ROOT.rglob("*") if p.suffix in (".py", ".md", ".ipynb")
             and not {"runs", ".git"} & set(p.parts) and p != STUDIES / "log.md"]  # verbatim
    for path in files:
        text = path.read_text()
        assert "docs/experiments" + ".md" not in text, path
        for name in re.findall(r"docs/experiments/([\w-]+\.md)", text):
            assert (STUDIES / name).is_file(), f"{path.relative_to(ROOT)} names {name}"
        if path.suffix == ".md":
            continue
        for line in text.splitlines():
            for m in re.finditer(r"§\s?\d", line):
                assert re.search(r"design|log\.md|paper|DHC", line[max(0, m.start() - 30):m.start()]), \
                    f"{path.relative_to(ROOT)}: a bare {line[m.start():m.start() + 5]!r}: {line.strip()[:80]}"


def test_the_code_maps_line_counts_are_within_ten_percent():
    text = (ROOT / "README.md").read_text()
    rows = re.findall(r"^\| `([\w/.]+)` \((\d+)( in all)?\)", text, re.M)
    assert {r[0] for r in rows} >= {"env.py", "cors.py", "model.py", "train.py", "evaluate.py"}
    for name, stated, _ in rows:
        path = ROOT / name
        files = sorted(path.glob("*.py")) if path.is_dir() else [path]
        lines = sum(len(f.read_text().splitlines()) for f in files)
        assert abs(lines - int(stated)) <= 0.1 * lines, f"{name}: README says {stated}, it has {lines}"


def quick_start_commands():
    text = (ROOT / "README.md").read_text()
    quick = text.split("## Quick start")[1].split("\n## ")[0]
    for block in re.findall(r"```bash\n(.*?)```", quick, re.S):
        for line in block.splitlines():
            for command in line.split("#")[0].split("&&"):
                words = shlex.split(command)
                if words[:1] == ["python"]:
                    yield words[1], words[2:]


def test_the_quick_start_commands_are_accepted_by_their_parsers():
    commands = list(quick_start_commands())
    assert ("train.py", ["--preset", "smoke"]) in commands
    assert ("evaluate.py", ["--limit", "20"]) in commands
    for script, flags in commands:
        if script == "train.py":
            T.parse_args(flags)
        else:
            assert script == "evaluate.py", script
            evaluate.build_parser().parse_args(flags)


def test_train_help_fits_a_screen_and_help_all_shows_every_flag(capsys):
    with pytest.raises(SystemExit):
        T.parse_args(["--help"])
    short = capsys.readouterr().out
    assert len(short.splitlines()) <= 60, len(short.splitlines())
    for flag in ("--preset", "--term", "--alpha", "--updates", "--seed", "--out", "--resume",
                 "--precision", "--threads", "--no-progress", "--help-all"):
        assert flag in short, flag
    with pytest.raises(SystemExit):
        T.parse_args(["--help-all"])
    every = capsys.readouterr().out
    for f in dataclasses.fields(T.Config):
        assert "--" + f.name.replace("_", "-") in every, f.name
        assert f.metadata["doc"], f"--{f.name} has no help text"
    for group in config.HELP_GROUPS:
        assert group + ":" in every
    for name, module in config.SWITCH_USERS.items():
        assert (ROOT / module).is_file() and f"--{name.replace('_', '-')}" in \
            (ROOT / module).read_text(), f"{module} does not use --{name}"


def test_config_defaults_are_the_cpu_preset_and_every_preset_is_what_it_was():
    """tests/data/presets.json: every preset's settings as they were when Config's defaults
    became the cpu preset's (issue 39); a preset that must change changes that file too."""
    stored = json.loads((ROOT / "tests" / "data" / "presets.json").read_text())
    assert sorted(stored) == sorted(T.PRESETS)
    for preset, settings in stored.items():
        now = json.loads(json.dumps(dataclasses.asdict(T.make_config(preset))))
        assert now == settings, preset
    assert T.PRESETS["cpu"] == {} and T.Config() == T.make_config("cpu")


if __name__ == "__main__":
    (STUDIES / "README.md").write_text(index_text())
    print(f"wrote {STUDIES / 'README.md'}")
