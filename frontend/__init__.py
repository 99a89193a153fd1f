"""visnav vision front end: images -> measurements (seed slides 10-18, 20-22). No I/O, no Zenoh."""
