"""Options that take files accept a shell-expanded list: `--motions data/*.bvh` arrives as several words after one
flag, and the words after the list still reach the options and arguments they belong to."""
from __future__ import annotations

import click
import h5py
from click.testing import CliRunner

from cli import occlu_cli
from cli.common import ListOption


def test_list_option_takes_words_up_to_the_next_option():
    @click.command()
    @click.option("--motions", cls=ListOption)
    @click.option("--out")
    @click.argument("rest", nargs=-1)
    def cmd(motions, out, rest):
        click.echo(repr((motions, out, rest)))

    r = CliRunner()
    assert r.invoke(cmd, ["--motions", "a.bvh", "b.bvh", "c.bvh", "--out", "x"]).output.strip() == \
        "(('a.bvh', 'b.bvh', 'c.bvh'), 'x', ())"
    assert r.invoke(cmd, ["--motions", "a", "--motions", "b", "--out", "x", "r"]).output.strip() == \
        "(('a', 'b'), 'x', ('r',))"
    assert r.invoke(cmd, ["r0", "--motions", "a", "b", "--", "r1"]).output.strip() == \
        "(('a', 'b'), None, ('r0', 'r1'))"


def test_generate_takes_an_expanded_list_of_motions(tmp_path):
    out = tmp_path / "d.h5"
    r = CliRunner().invoke(occlu_cli.main, ["generate", "--motions", "builtin:walk", "builtin:squat", "--fps", "30",
                                            "--window", "45", "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    with h5py.File(out) as f:
        sources = {s.decode() if isinstance(s, bytes) else str(s) for s in f["sequences"]["source"][()]}
    assert sources == {"builtin:walk", "builtin:squat"}


def test_kl_select_motions_list_does_not_swallow_candidates(tmp_path, monkeypatch):
    import occlu.analysis.kl_select as ks

    seen = {}

    def fake_run(cfg, progress=False):
        seen["cfg"] = cfg
        raise ks.InputError(None, "test", "stop here")

    monkeypatch.setattr(ks, "run_selection", fake_run)
    r = CliRunner().invoke(occlu_cli.main, ["kl-select", "--motions", "a.bvh", "b.bvh", "--candidates", "rig4",
                                            "rig8", "--out", str(tmp_path / "s.json")])
    assert r.exit_code == 2 and "stop here" in r.output, r.output
    assert seen["cfg"].motions == ["a.bvh", "b.bvh"] and seen["cfg"].candidates == ["rig4", "rig8"]
