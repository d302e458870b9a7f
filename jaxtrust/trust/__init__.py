"""Trust: the trustees' reward terms and ABI population, their training stage, and the
inference model that reads a partner's behaviour into Beta beliefs (its data, stage,
online belief and report)."""
