"""The paper's team study (Tasks A-H) replayed on simulated operators, with a
power analysis (`awac study`; docs/study.md).

Public API:

- `awac.study.operators`: `StudyParams`, `draw_operators`, `Operators`
- `awac.study.tasks`: `TASKS` (Table I), `run_task`
- `awac.study.controllers`: `OracleController`, `PolicyController`, `load_team`, `truth_hpm`
- `awac.study.run`: `simulate_study`, `study_results`, `study_entries`
- `awac.study.power`: `power_analysis`
- `awac.study.report`: `write_study`, `paper_findings`
- `awac.study.inputs`: `load_confusion`, `require_policy_hpm`
- `awac.study.stage`: the study stage (`StudySettings`, `StudyPower`, `build_study`;
  `awac study` and `awac.stages.study`)
"""
