"""Subjective sources beyond ISA: a column (or the six tlx_* columns) on a
declared scale; a value outside the scale is refused naming its trial and row;
the HPM's subjective axis is the scale's own (an affine change of scale moves
mu, sigma, A and the slope with it); the ISA default keeps its fingerprint."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fixtures import fake_upstream, synthetic_trials

import awac.cli
from hpm_fit.estimate import fit_hpm
from hpm_fit.subjective import ISA, SUBJECTIVE_SCALES, subjective_scale
from mocas_tools.artifacts import verify
from mocas_tools.errors import InputError
from mocas_tools.trials import TLX_COLUMNS

# A TLX answer as an affine image of the ISA rating: -2..2 onto 10..90.
TLX_PER_ISA, TLX_AT_ZERO = 20.0, 50.0


def with_tlx(trials):
    out = trials.drop(columns="isa")
    for column in TLX_COLUMNS:
        out[column] = TLX_AT_ZERO + TLX_PER_ISA * trials["isa"]
    return out


def test_nasa_tlx_is_fitted_on_its_own_axis():
    trials, objective = synthetic_trials(3, participants=8)
    by_isa = fit_hpm(trials, objective, beta=1.0, alpha=0.0, n_bootstrap=0)["sources"]["subjective"]
    by_tlx = fit_hpm(with_tlx(trials), objective, beta=1.0, alpha=0.0, n_bootstrap=0,
                     subjective=SUBJECTIVE_SCALES["nasa-tlx"])["sources"]["subjective"]
    assert by_tlx["mu"] == pytest.approx(TLX_AT_ZERO + TLX_PER_ISA * by_isa["mu"], rel=1e-3)
    assert by_tlx["sigma"] == pytest.approx(TLX_PER_ISA * by_isa["sigma"], rel=1e-3)
    assert by_tlx["A"] == pytest.approx(TLX_PER_ISA * by_isa["A"], rel=1e-3)
    assert by_tlx["cwl_per_camera"] == pytest.approx(TLX_PER_ISA * by_isa["cwl_per_camera"])
    assert by_tlx["cwl_range"] == pytest.approx([TLX_AT_ZERO + TLX_PER_ISA * v
                                                 for v in by_isa["cwl_range"]])


def test_a_tlx_total_in_the_isa_column_is_refused_naming_the_row():
    trials, objective = synthetic_trials(3, participants=8)
    trials["isa"] = TLX_AT_ZERO + TLX_PER_ISA * trials["isa"]
    with pytest.raises(InputError, match=r"trials: participant P01 trial 1 \(row 2\): isa [0-9.]+ "
                                         r"is outside the ISA rating scale -2\.\.2"):
        fit_hpm(trials, objective, n_bootstrap=0)
    total = trials.rename(columns={"isa": "tlx_total"})
    fitted = fit_hpm(total, objective, n_bootstrap=0,
                     subjective=subjective_scale(column="tlx_total", value_range="0,100"))
    assert fitted["sources"]["subjective"]["cwl_range"][1] > 2
    first = int((total["tlx_total"] > 40).to_numpy().argmax())
    row = total.iloc[first]
    with pytest.raises(InputError, match=rf"participant {row['participant']} trial {row['trial']} "
                                         rf"\(row {first + 2}\): tlx_total [0-9.]+ is outside the "
                                         r"column tlx_total scale 0\.\.40"):
        fit_hpm(total, objective, n_bootstrap=0,
                subjective=subjective_scale(column="tlx_total", value_range="0,40"))


def test_the_row_named_counts_the_trials_left_out_for_no_performance():
    trials, objective = synthetic_trials(3, participants=8)
    trials = trials.astype({"score": "float64"})
    trials.loc[0:2, "score"] = float("nan")   # not measured: left out before the scale check
    trials.loc[5, "isa"] = 7.0
    row = trials.iloc[5]
    with pytest.raises(InputError, match=rf"participant {row['participant']} trial "
                                         rf"{row['trial']} \(row 7\): isa 7 is outside"):
        fit_hpm(trials, objective, n_bootstrap=0)


@pytest.mark.parametrize("call, message", [
    (lambda: subjective_scale(column="tlx_total"), r"subjective_column 'tlx_total': give its "
                                                   r"scale's range with subjective_range LO,HI"),
    (lambda: subjective_scale("likert"), r"subjective 'likert': must be one of isa, nasa-tlx"),
    (lambda: subjective_scale(value_range="5,1"), r"expected finite LO < HI"),
    (lambda: subjective_scale(value_range="0;100"), r"expected LO,HI"),
])
def test_a_scale_is_declared_or_refused(call, message):
    with pytest.raises(InputError, match=message):
        call()


def test_a_registered_scales_range_can_be_redeclared():
    seven = subjective_scale("nasa-tlx", value_range="1,7")
    assert (seven.columns, seven.low, seven.high) == (tuple(TLX_COLUMNS), 1.0, 7.0)
    assert subjective_scale() == ISA


@pytest.fixture
def cli(monkeypatch):
    monkeypatch.setattr(awac.cli, "COMMAND_MODULES", ("fit-hpm",))
    return awac.cli.main


def _fit(cli, capsys, root, dataset, apm, *options) -> Path:
    assert cli(["fit-hpm", "--dataset", str(dataset), "--apm", str(apm), "--root", str(root),
                "--bootstrap", "0", "--quiet", *options]) == 0
    return Path(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.slow
def test_cli_scales_fingerprints_and_manifest(tmp_path, cli, capsys):
    trials, objective = synthetic_trials(4, participants=6)
    both = with_tlx(trials).assign(isa=trials["isa"])
    dataset, apm = fake_upstream(tmp_path, both, objective)
    default = _fit(cli, capsys, tmp_path, dataset, apm)
    assert _fit(cli, capsys, tmp_path, dataset, apm, "--subjective", "isa") == default
    assert "subjective_scale" not in verify(default, "fit-hpm")["info"]
    tlx = _fit(cli, capsys, tmp_path, dataset, apm, "--subjective", "nasa-tlx")
    assert tlx != default
    assert verify(tlx, "fit-hpm")["info"]["subjective_scale"] == {
        "name": "nasa-tlx", "columns": TLX_COLUMNS, "range": [0.0, 100.0]}
    mu = json.loads((tlx / "hpm.json").read_text())["sources"]["subjective"]["mu"]
    assert 10 < mu < 90
    # --beta 0 reads no subjective source: the scale changes nothing
    alone = _fit(cli, capsys, tmp_path, dataset, apm, "--alpha", "1", "--beta", "0")
    assert _fit(cli, capsys, tmp_path, dataset, apm, "--alpha", "1", "--beta", "0",
                "--subjective", "nasa-tlx") == alone
    assert _fit(cli, capsys, tmp_path, dataset, apm, "--alpha", "1", "--beta", "0",
                "--subjective-column", "tlx_mental") == alone   # no range needed: not read
    code = cli(["fit-hpm", "--dataset", str(dataset), "--apm", str(apm), "--root", str(tmp_path),
                "--subjective-column", "tlx_mental", "--subjective-range", "0,30"])
    err = capsys.readouterr().err.strip()
    assert code == awac.cli.EXIT_BAD_INPUT and len(err.splitlines()) == 1
    assert "is outside the column tlx_mental scale 0..30" in err
