"""The pipeline: one module per `dockxai` command, each handing work to the next through files.

Every stage module has the same shape:

- `Config`: a frozen dataclass, the single source of the command's defaults (with a docstring per
  field, which is also the option's `--help`) and of their checks: building a Config with a bad
  value raises DockxaiError in one line naming the option and the fix;
- `run(config, data, *, quiet, ...) -> Summary`: the work, reading and writing the files that
  `dockxai.layout.DataDir` names; the Summary's `output()` is what the command prints.

Importing a stage module is cheap, because the CLI imports every one for its Config: torch,
scikit-learn, matplotlib and joblib are imported inside `run` (and the helpers it calls).

Modules: collect, fit_lmt, fit_ort, fit_nnrt, fit_sr, dagger, simulate, evaluate, report, train_agent, explain.
"""
