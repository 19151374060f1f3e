"""The bottom layer, that every other folder may use: the game's numbers as data (``config``), the errors,
files written atomically and read with clear errors, seeds, the version, lazy exports, and pictures
(``rendering`` for top-down frames, ``plotting`` for headless figures). It imports nothing else of coplay's.
"""
