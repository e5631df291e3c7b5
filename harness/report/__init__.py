"""``fpilco report``: statistics, figures and the paper comparison of experiment folders."""
