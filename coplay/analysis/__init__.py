"""The paper's analysis. Built: the test-drive grid, agent correlations, cross-play, the co-learning
curve over participants, the score-against-correlation relation and the HTML report.

Not built yet: the whole study in simulation (``coplay study``).
"""
