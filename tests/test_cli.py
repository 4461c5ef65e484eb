"""The ``reranker`` CLI documents itself: every subcommand has a one-line description, every flag a help text
(with its default); one name per concept (``--scorer`` for a scorer checkpoint, ``--out`` for an output folder,
``--report`` for a report file); no command writes the tracked figures under ``benchmarks/results/`` by default."""

import argparse
from pathlib import Path

import pytest

from reranker.cli import build_parser


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def _options(p: argparse.ArgumentParser):
    return [a for a in p._actions if not isinstance(a, argparse._HelpAction)]


@pytest.mark.parametrize("name", sorted(_subcommands()))
def test_every_subcommand_and_flag_has_a_help_text(name):
    p = _subcommands()[name]
    assert p.description and "\n" not in p.description.strip(), name
    for a in _options(p):
        assert a.help and a.help != argparse.SUPPRESS, f"{name} {a.option_strings or a.dest}: no help"
    text = p.format_help()
    for a in _options(p):
        if a.option_strings and a.default not in (None, False, argparse.SUPPRESS) and not a.required:
            shown = f"(default: {a.default})" in " ".join(text.split()) or "default" in a.help
            assert shown, f"{name} {a.option_strings}: default not shown"


def test_one_name_per_concept():
    for name, p in _subcommands().items():
        for a in _options(p):
            assert "--checkpoint" not in a.option_strings, f"{name}: a scorer checkpoint is --scorer"
            if "--out" in a.option_strings:
                assert "folder" in a.help, f"{name} --out: an output folder (a report file is --report)"
            if "--report" in a.option_strings:
                assert "file" in a.help, f"{name} --report: a report file"


def test_no_command_writes_the_tracked_results_by_default():
    for name, p in _subcommands().items():
        for a in _options(p):
            if isinstance(a.default, (str, Path)):
                assert not Path(a.default).is_relative_to("benchmarks/results"), f"{name} {a.option_strings}"


def test_every_command_the_code_and_docs_name_exists():
    """A message or doc that says `reranker <command>` names a real subcommand (one said `reranker train`); the
    changelog, which names old commands on purpose, aside."""
    import re

    repo = Path(__file__).resolve().parent.parent
    known = set(_subcommands())
    named = re.compile(r"`(?:\.venv/bin/)?reranker ([a-z][a-z-]*)")
    files = [*(p for p in repo.glob("*.md") if p.name != "CHANGELOG.md"),
             *[p for d in ("reranker", "policies", "envs", "lerobot_policy_reranker", "benchmarks", "scripts")
               for p in (repo / d).rglob("*") if p.suffix in (".py", ".sh", ".md")]]
    bad = sorted({(str(f.relative_to(repo)), m) for f in files if "results" not in f.parts
                  for m in named.findall(f.read_text()) if m not in known})
    assert not bad, bad


def test_scorer_multiseed_passes_the_three_splits_and_the_output_folder(monkeypatch, tmp_path):
    """``scorer-multiseed`` calls ``multiseed(cfg, train, val, test, out, seeds=..., progress=...)``: each split
    in its place (the call spread a list of three splits before ``out``, which mypy cannot check)."""
    import reranker.scorer.data as data
    import reranker.scorer.train as train

    monkeypatch.setattr(data, "load_split", lambda cfg, split, size: f"ds:{split}")
    calls = []
    monkeypatch.setattr(train, "multiseed", lambda *a, **kw: calls.append((a, kw)))
    args = build_parser().parse_args(["scorer-multiseed", "--config", "configs/scorer/tiny.yaml",
                                      "--out", str(tmp_path), "--seeds", "3", "4", "--quiet"])
    assert args.func(args) == 0
    ((a, kw),) = calls
    cfg = a[0]
    assert a[1:] == (f"ds:{cfg.data.train_split}", f"ds:{cfg.data.val_split}", f"ds:{cfg.data.test_split}",
                     str(tmp_path))
    assert kw == {"seeds": [3, 4], "progress": False}
