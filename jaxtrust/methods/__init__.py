"""The co-play learners: the trustor (TrustPOMDP, its continuous variant, POMDP) and
the zero-shot baselines (FCP, MEP)."""
