"""The service's nodes: each talks only over the bus (DESIGN.md "Data flow").

driver (the simulated robot; a real robot driver speaks the same messages),
frontend (images -> target matches), estimator (measurements -> iSAM2 ->
estimates, graph and estimate queryables), planner (the mission over a
bus-backed MissionContext, then navigation requests), recorder (everything
into MCAP). `runner` composes them in one process or one process per node.
"""
