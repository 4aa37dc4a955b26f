"""The study's report: a small document model (Markdown and HTML), the thesis' reference values
and the sections built from the stage outputs. `dockxai report` (`dockxai.stages.report`) writes it."""
