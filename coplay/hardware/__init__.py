"""The lab's hardware: the UR10 through ur_rtde, OptiTrack Motive through NatNet, and the safety around them.

Built so far: ``mocap`` (OptiTrackMocap), ``robot`` (URRobot), ``safety``.
"""
