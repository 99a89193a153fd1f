"""The service's nodes: each talks only over the bus (DESIGN.md "Data flow").

driver (the simulated robot; a real robot driver speaks the same messages),
estimator (measurements -> iSAM2 -> estimates, graph and estimate
queryables), planner (the mission over a bus-backed MissionContext, with the
front-end library's vision in its process, then navigation requests),
recorder (everything into MCAP). `runner` composes them in one process or one
process per node.
"""
