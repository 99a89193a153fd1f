"""visnav estimator core: measurements -> GTSAM factors, iSAM2, batch LM, EKF baseline (seed slides 30-39).
No I/O, no Zenoh."""
