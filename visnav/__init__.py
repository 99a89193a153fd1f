"""visnav core: the pieces every layer shares (error root, SE(2) helpers).

The product's code lives in three packages that depend downwards only:
``frontend`` (images -> measurements), ``factors`` (measurements -> GTSAM) and
``service`` (bus, nodes, mission, simulator, CLI). This package sits below all three.
"""
