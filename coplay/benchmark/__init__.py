"""The benchmark: the held-out partner suites and the evaluation of any agent against them."""
