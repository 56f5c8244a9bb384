"""Paper reproduction: the paper's team-performance statistics and figures from its own data.

- :mod:`awac.reproduce.paper_data` - Tables S1 and S3 (16 teams x 4 tasks), shipped in ``data/``.
- :mod:`awac.reproduce.paper_numbers` - every statistic the paper prints, with its location.
- :mod:`awac.reproduce.stats` - rm-ANOVA, post-hoc paired t-tests, p-value trend,
  between-groups ANOVA, on any wide (subjects x conditions) table.
- :mod:`awac.reproduce.compare` - ours beside the paper's, every mismatch explained.
- :mod:`awac.reproduce.figures` - the figures, from plain data.
- :mod:`awac.reproduce.report` - numbers.json and report.md.
- :mod:`awac.reproduce.build` - all of it into one folder.
- :mod:`awac.reproduce.stage` - the reproduce stage (``awac reproduce``, ``awac.stages.reproduce``).
"""
