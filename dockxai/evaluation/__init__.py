"""Judging the trees, as plain functions over loaded models: `models` (the model library and
controllers built from it), `closed_loop` (configurations sailing the same starts, depth choice),
`offline` (test-split scores), `scenarios` (traces from the thesis' Table 4.1 pose), `metrics`."""
