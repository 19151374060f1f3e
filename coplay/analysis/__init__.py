"""The paper's analysis. Built: the test-drive grid, agent correlations and cross-play.

Not built yet: learning curves over participants, the score-against-correlation
relation, the report and the study.
"""
