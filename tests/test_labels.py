"""Any ordered label set: the label rules of mocas_tools.labels on trials
tables, and prepare with a label column, thresholds and quantiles (the bags
are written by the mcap library, tests/bag_fixtures.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from bag_fixtures import TEST_RATE, write_folder, write_spec
from sklearn.metrics import balanced_accuracy_score, roc_auc_score

from awac.cli import main
from mocas_tools.errors import InputError
from mocas_tools.labels import label_rule
from mocas_tools.prepare import PrepareOptions, prepare
from mocas_tools.spec import load_spec
from mocas_tools.trials import read_trials_table
from mocas_tools.windows import read_windows


def table(**columns) -> pd.DataFrame:
    count = len(next(iter(columns.values())))
    return pd.DataFrame({"participant": columns.pop("participant", ["P01"] * count), **columns})


def test_thresholds_put_a_value_on_a_cut_in_the_lower_class():
    rule = label_rule(labels=("low", "medium", "high"), label_from="stress", thresholds=(3, 6))
    trials = table(stress=[1, 3, 3.5, 6, 6.01, 9])
    assert rule.trial_labels(trials).tolist() == [0, 0, 1, 1, 2, 2]


def test_quantiles_over_all_trials_or_within_each_participant():
    values = [1, 2, 3, 4, 10, 20, 30, 40]
    participants = ["P01"] * 4 + ["P02"] * 4
    trials = table(participant=participants, stress=values)
    over_all = label_rule(labels=("rest", "stress"), label_from="stress", quantiles="all")
    # median of all eight is 7: the whole of P01 below it
    assert over_all.trial_labels(trials).tolist() == [0, 0, 0, 0, 1, 1, 1, 1]
    per_participant = label_rule(labels=("rest", "stress"), label_from="stress",
                                 quantiles="participant")
    assert per_participant.trial_labels(trials).tolist() == [0, 0, 1, 1, 0, 0, 1, 1]
    four = label_rule(labels=("a", "b", "c", "d"), label_from="stress", quantiles="participant")
    assert four.trial_labels(trials).tolist() == [0, 1, 2, 3, 0, 1, 2, 3]


def test_the_isa_tertile_rule_is_the_quantile_rule_with_three_classes():
    isa = [-2, -1, 0, 1, 2, 2]
    tertiles = label_rule("isa-tertiles").trial_labels(table(isa=isa))
    general = label_rule(labels=("low", "medium", "high"), label_from="isa", quantiles="all")
    assert tertiles.tolist() == general.trial_labels(table(isa=isa)).tolist() == [0, 0, 1, 1, 2, 2]


def test_label_column_classes_keep_the_order_given():
    trials = table(label=["stress", "rest", " stress"])
    assert label_rule(labels=("rest", "stress")).trial_labels(trials).tolist() == [1, 0, 1]
    assert label_rule(labels=("stress", "rest")).trial_labels(trials).tolist() == [0, 1, 0]


def test_an_unlisted_label_is_refused_naming_the_row():
    trials = table(label=["rest", "stress", "Stroop"])
    with pytest.raises(InputError, match=r"trials\.csv: row 4: label 'Stroop' is not one of "
                                         r"rest, stress \(--labels\)"):
        label_rule(labels=("rest", "stress")).trial_labels(trials)
    with pytest.raises(InputError, match=r"row 3: label rule thresholds needs a number in column "
                                         r"stress for every trial, got 'high'"):
        label_rule(labels=("a", "b"), label_from="stress", thresholds=(5,)).trial_labels(
            table(stress=["1", "high"]))


def test_a_long_unlisted_label_is_shown_cut():
    trials = table(label=["rest", "x" * 100_000])
    with pytest.raises(InputError) as caught:
        label_rule(labels=("rest", "stress")).trial_labels(trials)
    assert len(str(caught.value)) < 200 and "'xxx" in str(caught.value)


@pytest.mark.parametrize("options, message", [
    ({"labels": ("rest",)}, r"labels 'rest': name two or more classes"),
    ({"labels": ("rest", "rest")}, r"class 'rest' is named twice"),
    ({"labels": ("rest", "a b")}, r"class 'a b' must be letters"),
    ({"labels": ("a", "b", "c"), "label_from": "s", "thresholds": (3,)},
     r"thresholds '3': 3 classes need 2 threshold"),
    ({"labels": ("a", "b", "c"), "label_from": "s", "thresholds": (6, 3)}, r"must be finite and "
                                                                            r"increasing"),
    ({"labels": ("a", "b"), "label_from": "s"}, r"give either --thresholds"),
    ({"labels": ("a", "b"), "thresholds": (3,)},
     r"thresholds '3': cuts a numeric column: name it with --label-from"),
    ({"labels": ("a", "b"), "label_from": "s", "quantiles": "week"},
     r"quantiles 'week': must be one of all, participant"),
    ({"name": "isa-tertiles", "labels": ("a", "b")}, r"makes the classes low, medium, high"),
    ({"name": "thresholds", "labels": ("a", "b")}, r"they make the label rule"),
])
def test_bad_label_options_are_one_line(options, message):
    with pytest.raises(InputError, match=message):
        label_rule(**options)


def run(folder, root, **options):
    return prepare(folder, load_spec(write_spec(folder)),
                   PrepareOptions(rate_hz=TEST_RATE, **options), root)


def test_prepare_by_a_label_column_records_the_classes_and_reports_an_empty_one(tmp_path, capsys):
    folder = write_folder(tmp_path / "rec")
    trials = pd.read_csv(folder / "trials.csv").drop(columns="workload")
    trials["label"] = ["rest", "stress", "stress", "rest"]
    trials.to_csv(folder / "trials.csv", index=False)
    path = run(folder, tmp_path / "root", labels=("rest", "stroop", "stress"))
    info = json.loads((path / "manifest.json").read_text())
    assert info["info"]["labels"] == ["rest", "stroop", "stress"]
    assert info["info"]["label_rule"] == "label"
    assert info["info"]["label_trials"] == {"rest": 2, "stroop": 0, "stress": 2}
    assert info["params"]["labels"] == ["rest", "stroop", "stress"]
    assert "no trial has class stroop" in capsys.readouterr().err
    meta = read_windows(path).meta
    by_trial = meta.groupby(["participant", "trial"])["label"].first().tolist()
    assert by_trial == [0, 2, 2, 0]


def test_the_default_rule_keeps_its_fingerprint_params():
    # No label parameter enters a three-level rule's params (datasets made
    # before label sets keep their fingerprints).
    assert PrepareOptions().to_json() == {"window_s": 1.0, "hop_s": 1.0, "rate_hz": 100.0,
                                          "label_rule": "workload", "gap_tolerance_s": 0.1,
                                          "skip_bad": False}
    assert set(PrepareOptions(label_rule="isa-tertiles").to_json()) == set(
        PrepareOptions().to_json())
    assert PrepareOptions(labels=("a", "b"), label_from="s", thresholds=(3,)).to_json()[
        "thresholds"] == [3.0]


def test_a_label_column_beside_workload_needs_labels_to_say_which(tmp_path):
    folder = write_folder(tmp_path / "rec")
    trials = pd.read_csv(folder / "trials.csv")
    trials["label"] = ["rest", "stress", "stress", "rest"]
    trials.to_csv(folder / "trials.csv", index=False)
    with pytest.raises(InputError, match=r"has a label column and a workload column: --labels"):
        run(folder, tmp_path / "root")
    table_read = read_trials_table(folder, label_rule(labels=("rest", "stress")))
    assert label_rule(labels=("rest", "stress")).trial_labels(table_read).tolist() == [0, 1, 1, 0]


def test_a_label_column_without_labels_is_pointed_to_them(tmp_path):
    (tmp_path / "trials.csv").write_text("participant,trial,recording,start_ns,end_ns,label\n"
                                         "P01,1,x.mcap,1,2,rest\n")
    with pytest.raises(InputError, match=r"missing required column\(s\) workload .*; its label "
                                         r"column needs --labels A,B,\.\.\. naming the classes"):
        read_trials_table(tmp_path)


def test_cli_thresholds_on_a_self_rating(tmp_path, capsys):
    folder = write_folder(tmp_path / "rec", participants=("P01", "P02", "P03"))
    trials = pd.read_csv(folder / "trials.csv")
    trials["stress_score"] = [1, 4, 9, 3, 7, 5]
    trials.to_csv(folder / "trials.csv", index=False)
    write_spec(folder)
    code = main(["prepare", str(folder), "--spec", str(folder / "spec.toml"), "--rate",
                 str(TEST_RATE), "--root", str(tmp_path / "root"), "--quiet",
                 "--label-from", "stress_score", "--thresholds", "3,6",
                 "--labels", "low,medium,high"])
    assert code == 0
    path = capsys.readouterr().out.strip().splitlines()[-1]
    manifest = json.loads((Path(path) / "manifest.json").read_text())
    assert manifest["info"]["label_params"] == {"labels": ["low", "medium", "high"],
                                                "label_from": "stress_score",
                                                "thresholds": [3.0, 6.0]}
    meta = read_windows(path).meta
    labels = meta.groupby(["participant", "trial"])["label"].first().to_numpy()
    np.testing.assert_array_equal(labels, [0, 1, 2, 0, 2, 1])
    code = main(["prepare", str(folder), "--spec", str(folder / "spec.toml"), "--root",
                 str(tmp_path / "root2"), "--label-from", "stress_score", "--labels", "a,b"])
    assert code != 0
    assert "give either --thresholds" in capsys.readouterr().err
    assert not (tmp_path / "root2" / "datasets").exists() or not any(
        (tmp_path / "root2" / "datasets").iterdir())


# ------------------------------------------------------------ through the whole chain

TINY_APM = ["--folds", "3", "--max-epochs", "1", "--batch-size", "8", "--husformer.width", "10",
            "--husformer.layers", "1", "--jobs", "1", "--quiet"]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """Four participants, four trials each, with a label column (rest, stress)
    and a 1-9 self-rating; cameras and score vary, as fit-hpm needs."""
    folder = write_folder(tmp_path_factory.mktemp("labels") / "rec",
                          participants=("P01", "P02", "P03", "P04"), trials=(1, 2, 3, 4))
    trials = pd.read_csv(folder / "trials.csv").drop(columns="workload")
    trials["label"] = np.where(trials["trial"] <= 2, "rest", "stress")
    trials["stress_score"] = [1, 3, 6, 9, 2, 4, 5, 8, 1, 2, 7, 9, 3, 5, 6, 7]
    trials["cameras"] = trials["trial"] + 1
    trials["score"] = [5, 6, 4, 3, 6, 7, 5, 4, 5, 5, 6, 3, 4, 6, 5, 3]
    trials.to_csv(folder / "trials.csv", index=False)
    write_spec(folder)
    return folder


def chain(study, root, label_options, capsys):
    """prepare -> fit-apm -> fit-hpm on the CLI; the three artifacts."""
    def awac(*argv):
        capsys.readouterr()
        assert main([*argv, "--root", str(root)]) == 0, capsys.readouterr().err
        return Path(capsys.readouterr().out.strip().splitlines()[-1])

    dataset = awac("prepare", str(study), "--spec", str(study / "spec.toml"), "--rate",
                   str(TEST_RATE), "--quiet", *label_options)
    apm = awac("fit-apm", str(dataset), *TINY_APM)
    hpm = awac("fit-hpm", "--dataset", str(dataset), "--apm", str(apm), "--bootstrap", "0",
               "--quiet")
    return dataset, apm, hpm


def check_classes_throughout(dataset, apm, hpm, classes):
    from husformer.inference import load_pretrained

    count = len(classes)
    metrics = json.loads((apm / "metrics.json").read_text())
    assert metrics["labels"] == list(classes)
    for model in ("husformer", "majority", "logistic_regression"):
        assert list(metrics[model]["pooled"]["per_class"]) == list(classes)
        matrix = np.asarray(metrics[model]["confusion_matrix"])
        assert matrix.shape == (count, count) and matrix.sum() == metrics["windows"]
    fold = json.loads((apm / "fold_0" / "metrics.json").read_text())
    assert list(fold["husformer"]["per_class"]) == list(classes)
    oof = pd.read_parquet(apm / "oof.parquet")
    # Each fold's balanced accuracy is scikit-learn's on that fold's out-of-fold
    # windows (and with two classes, its AUROC that of the second class's probability).
    folds = [rows for _, rows in oof.groupby("fold", sort=True)]
    np.testing.assert_allclose(
        metrics["balanced_accuracy"]["per_fold"],
        [balanced_accuracy_score(rows["label"], rows["pred"]) for rows in folds])
    if count == 2 and "auroc" in metrics:
        np.testing.assert_allclose(
            metrics["auroc"]["per_fold"],
            [roc_auc_score(rows["label"], rows[f"prob_{classes[1]}"]) for rows in folds])
    probability = [f"prob_{name}" for name in classes]
    assert list(oof.columns) == ["participant", "trial", "window", "label", "fold", *probability,
                                 "pred", "expected_cwl"]
    # Class k of K sits at 2k/(K-1): the ends of every scale are 0 and 2.
    levels = np.arange(count) * 2 / (count - 1)
    np.testing.assert_allclose(oof["expected_cwl"], oof[probability].to_numpy() @ levels,
                               atol=1e-5)
    predictor = load_pretrained(apm, backend="torch")
    assert predictor.labels == list(classes)
    windows = read_windows(dataset)
    batch = {name: array[:5] for name, array in windows.arrays.items()}
    frame = predictor.predict_frame(batch)
    assert list(frame.columns) == probability and len(frame) == 5
    np.testing.assert_allclose(frame.to_numpy(), predictor.predict_proba(batch), atol=1e-6)
    assert predictor.stream().labels == list(classes)
    hpm_info = json.loads((hpm / "manifest.json").read_text())["info"]
    assert hpm_info["objective_scale"] == {"labels": list(classes), "cwl": levels.tolist()}


@pytest.mark.slow
def test_two_classes_from_a_label_column_through_fit_apm_and_fit_hpm(study, tmp_path, capsys):
    dataset, apm, hpm = chain(study, tmp_path, ["--labels", "rest,stress"], capsys)
    check_classes_throughout(dataset, apm, hpm, ("rest", "stress"))
    assert set(pd.read_parquet(apm / "oof.parquet")["label"]) == {0, 1}


@pytest.mark.slow
def test_four_classes_from_self_rating_quantiles_through_fit_apm_and_fit_hpm(study, tmp_path,
                                                                               capsys):
    dataset, apm, hpm = chain(study, tmp_path, ["--label-from", "stress_score", "--quantiles",
                                                "participant", "--labels", "q1,q2,q3,q4"], capsys)
    check_classes_throughout(dataset, apm, hpm, ("q1", "q2", "q3", "q4"))
    info = json.loads((dataset / "manifest.json").read_text())["info"]
    assert info["label_trials"] == {"q1": 4, "q2": 4, "q3": 4, "q4": 4}


# ------------------------------------------------------------ metrics and the CWL scale

def test_metrics_name_each_class_and_cover_exactly_the_datasets_classes():
    from husformer.cv import classification_metrics

    truth = np.array([0, 0, 1, 1, 1])
    predicted = np.array([0, 1, 1, 1, 0])
    probabilities = np.array([[0.9, 0.1], [0.4, 0.6], [0.2, 0.8], [0.3, 0.7], [0.6, 0.4]])
    metrics = classification_metrics(truth, predicted, ("rest", "stress"), probabilities)
    assert list(metrics["per_class"]) == ["rest", "stress"]
    assert metrics["per_class"]["stress"] == {"precision": 2 / 3, "recall": 2 / 3,
                                              "f1": pytest.approx(2 / 3), "support": 3}
    assert metrics["confusion_matrix"] == [[1, 1], [1, 2]]
    assert metrics["macro_f1"] == pytest.approx((0.5 + 2 / 3) / 2)
    assert metrics["balanced_accuracy"] == pytest.approx((0.5 + 2 / 3) / 2)
    # 5 of the 6 (stress, rest) pairs are ranked right: 0.8, 0.7 and 0.4 over 0.1 and 0.6
    assert metrics["auroc"] == pytest.approx(5 / 6)


def test_auroc_of_more_classes_is_one_vs_rest_over_the_classes_present():
    from sklearn.metrics import roc_auc_score

    from husformer.cv import auroc

    rng = np.random.default_rng(0)
    probabilities = rng.dirichlet(np.ones(4), size=40)
    truth = rng.integers(0, 4, size=40)
    assert auroc(truth, probabilities) == pytest.approx(
        roc_auc_score(truth, probabilities, multi_class="ovr", average="macro"))
    missing_one = np.where(truth == 3, 2, truth)   # class 3 absent from the windows
    kept = probabilities[:, :3] / probabilities[:, :3].sum(axis=1, keepdims=True)
    assert auroc(missing_one, probabilities) == pytest.approx(
        roc_auc_score(missing_one, kept, multi_class="ovr", average="macro"))
    assert auroc(np.zeros(5, dtype=int), probabilities[:5]) is None


def test_three_classes_sit_exactly_at_0_1_2_and_every_scale_spans_0_to_2():
    from husformer.config import cwl_levels

    assert cwl_levels(3).tolist() == [0.0, 1.0, 2.0]   # bit for bit: the demo's numbers stay
    assert cwl_levels(2).tolist() == [0.0, 2.0]
    np.testing.assert_allclose(cwl_levels(4), [0, 2 / 3, 4 / 3, 2])
    with pytest.raises(InputError, match="two or more classes"):
        cwl_levels(1)


def test_a_dataset_without_recorded_classes_is_low_medium_high():
    from mocas_tools.windows import dataset_labels

    assert dataset_labels({"info": {}}) == ["low", "medium", "high"]
    assert dataset_labels({"info": {"labels": ["rest", "stress"]}}) == ["rest", "stress"]


def test_fit_apm_names_the_datasets_class_when_only_one_is_left():
    from husformer.fit_apm import check_classes

    meta = pd.DataFrame({"label": [1, 1, 1]})
    with pytest.raises(InputError, match="every window has label 'stress'"):
        check_classes(meta, [], "ds", ["rest", "stress"])
    with pytest.raises(InputError, match=r"windows with label 2, but the dataset's classes are "
                                         r"rest, stress"):
        check_classes(pd.DataFrame({"label": [0, 2]}), [], "ds", ["rest", "stress"])


def test_a_windowed_csv_takes_no_label_options(tmp_path, capsys):
    assert main(["prepare", str(tmp_path), "--spec", "husformer_csv", "--labels", "a,b",
                 "--root", str(tmp_path / "root")]) != 0
    assert "whose rows carry their own label" in capsys.readouterr().err


@pytest.mark.slow
def test_the_onnx_graph_names_its_classes_and_gives_one_column_each(tmp_path):
    from husformer.configs import HusformerConfig
    from husformer.export import export_onnx, onnx_labels
    from husformer.inference import Predictor
    from husformer.model import Husformer

    config = HusformerConfig.from_manifest({"eeg": {"channels": 2, "samples": 8}},
                                           labels=["rest", "stress"], width=10,
                                           layers=1)
    model = Husformer(config)
    assert onnx_labels(export_onnx(model, tmp_path / "model.onnx")) == ["rest", "stress"]
    (tmp_path / "not.onnx").write_bytes(b"not an ONNX graph")
    with pytest.raises(InputError, match="not a readable ONNX graph"):
        onnx_labels(tmp_path / "not.onnx")
    import onnx

    graph = onnx.load(str(tmp_path / "model.onnx"))
    onnx.helper.set_model_props(graph, {"labels": "{rest"})
    onnx.save(graph, str(tmp_path / "bad-labels.onnx"))
    with pytest.raises(InputError, match="not a JSON list of class names"):
        onnx_labels(tmp_path / "bad-labels.onnx")
    predictor = Predictor(model, backend="onnx", onnx_path=tmp_path / "model.onnx")
    window = {"eeg": np.zeros((3, 2, 8), np.float32)}
    assert predictor.predict_proba(window).shape == (3, 2)
    assert predictor.probability_columns == ["prob_rest", "prob_stress"]
