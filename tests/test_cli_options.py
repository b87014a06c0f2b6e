"""The options every command shares: the one key=value parser (``--set``, ``--model-param``, ``tune --space``)
and the one meaning of ``--seeds``. Catches a parser that takes an empty or repeated key silently (the last one
winning), boolean words that mean something in one option and nothing in another, and ``--seeds`` read as a
count by one command and as a seed by another."""
from __future__ import annotations

import argparse

import pytest

import genfilter as gf
from genfilter.cli import build_parser, main
from genfilter.cli.common import _chosen_seeds, _parse_sets, _seeds_arg
from genfilter.experiment.bench import bench_specs
from genfilter.experiment.sweep import load_sweep
from genfilter.params import parse_bool, parse_pairs, parse_params, parse_scalar, parse_settings, parse_value


# -- key=value -----------------------------------------------------------------------------------------
def test_pairs_split_at_the_first_equals_and_refuse_empty_and_repeated_keys():
    assert parse_pairs(["a=1", " b =x=y", "c="]) == {"a": "1", "b": "x=y", "c": ""}
    assert parse_pairs(None) == {}
    for items, match in ((["a"], "--set expects key=value, got 'a'"), (["=1"], "key before '=' is empty"),
                         (["  =1"], "key before '=' is empty"), (["a=1", "a=2"], "key 'a' is given twice"),
                         (["a=1", " a=2"], "key 'a' is given twice")):
        with pytest.raises(ValueError, match=match):
            parse_pairs(items)


def test_every_key_value_option_refuses_empty_and_repeated_keys_in_one_line():
    cls = gf.filters.get_class("fmf").Params
    for parse in (lambda items: parse_settings(cls, items), parse_params):
        with pytest.raises(ValueError, match="given twice"):
            parse(["width=8", "width=16"])
        with pytest.raises(ValueError, match="is empty"):
            parse(["=8"])
    with pytest.raises(ValueError, match="given twice"):
        _parse_sets(["width=8", "width=16"], ["fmf"])
    with pytest.raises(ValueError, match="key after 'fmf.' is empty"):
        _parse_sets(["fmf.=8"], ["fmf"])


def test_booleans_are_true_false_or_1_0_in_any_case_and_nothing_else():
    assert [parse_bool(t) for t in ("true", "TRUE", " True ", "1", "false", "False", "0")] == \
        [True, True, True, True, False, False, False]
    for word in ("yes", "no", "on", "off", "t", "2", ""):
        with pytest.raises(ValueError, match="true or false"):
            parse_bool(word)
    layer = gf.filters.get_class("fmf").Params
    assert parse_value(layer, "layernorm", "1") is True and parse_value(layer, "layernorm", "FALSE") is False
    with pytest.raises(ValueError, match="layernorm"):
        parse_value(layer, "layernorm", "on")
    # untyped (--model-param): the words are booleans, the digits stay integers
    assert parse_scalar("true") is True and parse_scalar("False") is False and parse_scalar("1") == 1


def test_values_are_typed_by_the_parameter_or_read_as_scalars():
    cls = gf.filters.get_class("sbf").Params
    assert parse_settings(cls, ["members=2", "g=0.5", "confine=false", "kernel=regression", "spinup_iters=1e3"]) == \
        {"members": 2, "g": 0.5, "confine": False, "kernel": "regression", "spinup_iters": 1000}
    with pytest.raises(ValueError, match="cannot read 'many' as int"):
        parse_value(cls, "members", "many")
    assert parse_params(["dt=0.1", "n=3", "names=[1, 2]", "method=rk4", "scale=none"]) == \
        {"dt": 0.1, "n": 3, "names": [1, 2], "method": "rk4", "scale": None}
    with pytest.raises(ValueError, match="not a parameter name"):
        parse_params(["1a=2"])


def test_a_filters_own_set_wins_over_a_plain_key_in_either_order():
    for items in (["width=8", "fmf.width=16"], ["fmf.width=16", "width=8"]):
        sets = _parse_sets(items, ["fmf", "otf"])
        assert sets["fmf"]["width"] == 16 and sets["otf"]["width"] == 8


def test_the_commands_refuse_a_repeated_key_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", "--filter", "enkf", "--dim", "2", "-N", "20", "--steps", "1", "--set", "inflation=1.0",
                 "--set", "inflation=1.1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'inflation' is given twice" in err and not out.exists()
    assert main(["assimilate", "--model", "quadratic", "--model-param", "dim=2", "--model-param", "dim=4",
                 "--observations", str(tmp_path / "y.csv"), "--filter", "enkf", "--out", str(out)]) == 2
    assert "--model-param: key 'dim' is given twice" in capsys.readouterr().err
    assert main(["tune", "stage1", "--filter", "fmf", "--space", "lr=off", "--space", "lr=log:1e-4:1e-2",
                 "--storage", f"sqlite:///{tmp_path / 't.db'}"]) == 2
    assert "--space: key 'lr' is given twice" in capsys.readouterr().err
    assert not (tmp_path / "t.db").exists()


# -- --seeds -------------------------------------------------------------------------------------------
def test_seeds_are_a_count_from_zero_or_the_seeds_themselves():
    assert _seeds_arg("3") == (0, 1, 2) and _seeds_arg("1") == (0,)
    assert _seeds_arg("1000,1001") == (1000, 1001) and _seeds_arg("2000-2003") == (2000, 2001, 2002, 2003)
    assert _seeds_arg("5-5") == (5,) and _seeds_arg("7,") == (7,) and _seeds_arg("1-2,9") == (1, 2, 9)
    for bad in ("0", "", "a", "3-1", "1,1", "0-2,1", "-1", "1.5"):
        with pytest.raises(argparse.ArgumentTypeError):
            _seeds_arg(bad)


@pytest.mark.parametrize("command", [["bench"], ["sweep", "dim"], ["reproduce"], ["tune", "stage1"]])
def test_every_command_reads_seeds_and_seed_alike(command):
    parse = build_parser().parse_args
    assert parse(command + ["--seeds", "3"]).seeds == (0, 1, 2)
    assert parse(command + ["--seeds", "1000-1001"]).seeds == (1000, 1001)
    assert _chosen_seeds(parse(command + ["--seed", "7"]), None) == (7,)
    with pytest.raises(ValueError, match="not allowed with"):
        parse(command + ["--seed", "7", "--seeds", "2"])


def test_the_seed_defaults_and_the_runs_they_make():
    parse = build_parser().parse_args
    assert _chosen_seeds(parse(["bench"]), (0,)) == (0,)
    assert _chosen_seeds(parse(["tune", "stage1"]), (1000, 1001)) == (1000, 1001)
    specs = bench_specs(["enkf"], [100], dim=2, n_steps=1, seeds=(3, 5))
    assert sorted(s.seed for s in specs) == [3, 5]
    assert sorted(s.seed for s in bench_specs(["enkf"], [100], dim=2, n_steps=1, seeds=2)) == [0, 1]
    counted, listed = load_sweep("dim", "quick", seeds=3), load_sweep("dim", "quick", seeds=(4, 9))
    assert {s.seed for s in counted.specs()} == {0, 1, 2} and counted.seeds == 3
    assert {s.seed for s in listed.specs()} == {4, 9} and listed.seeds == 2
