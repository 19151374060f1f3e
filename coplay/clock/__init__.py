"""Real time, below every tray that keeps it: the control frame's clock (``frame_clock.FrameClock``), every wait,
deadline and watchdog period (``timing.LabTiming``), and the safety events and their log (``safety``).
"""
