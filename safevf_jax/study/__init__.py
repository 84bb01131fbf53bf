"""Studies: a ``StudySpec`` per env, run by ``run_study`` into a run folder
with results.json, table.md, metrics, figures and checkpoints."""
