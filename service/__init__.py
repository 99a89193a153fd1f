"""visnav service: messages, Zenoh bus, nodes, the simulated robot, planners, MCAP logs and the CLI."""
