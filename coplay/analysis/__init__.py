"""The paper's analysis. Built: the test-drive grid and agent correlations.

Not built yet: cross-play, the learning curves over participants, the report and the study.
"""
