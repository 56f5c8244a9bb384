"""The synthetic MOCAS-style cohort behind `awac simulate` (docs/synthetic-cohort.md).

- `params`: `CohortParams`, every generating parameter, and the presets tiny/default/mocas;
- `model`: participants, trial plans, the latent CWL over time, answers and score;
- `signals`: the sensor streams of one trial's bag;
- `write`: MCAP and ROS2 Foxy sqlite3 bag writers;
- `cohort`: `generate_cohort(folder, params, seed, bag_format)`, the whole recordings folder;
- `check`: `quick_classifier_check(cohort_dir)`, learnable but not trivial?
"""
