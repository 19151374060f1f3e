"""Stand-ins for the lab's machines (Motive, the UR controller) and a simulated lab, for the tests."""

# The stand-ins play machines of their own, which a busy test machine must not starve: they run ahead of coplay's
# real-time process (-10) and of the tests (0) where the OS allows it (root, CAP_SYS_NICE).
STANDIN_NICE = -15
