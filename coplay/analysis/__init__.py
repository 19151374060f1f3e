"""The paper's analysis: the test-drive grid and agent correlations, cross-play (with the paper's
own-agent-first-and-last order), learning curves over participants, the score-against-correlation
relation, the HTML report, and the whole study in simulation (``coplay study``).
"""
