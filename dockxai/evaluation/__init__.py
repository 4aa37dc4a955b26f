"""Judging the trees: offline metrics, closed-loop runs, scenario traces."""
