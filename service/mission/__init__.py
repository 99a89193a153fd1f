"""The thesis' mission (seed slides 9, 19-36): room estimation, single image cover, coverage, graph, navigation."""
