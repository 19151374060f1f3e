"""The paper's analysis. Built: the test-drive grid, agent correlations, cross-play, the co-learning
curve over participants and the score-against-correlation relation.

Not built yet: the report (``coplay report``) and the whole study in simulation (``coplay study``).
"""
