"""Evaluation against the rule-based partners, statistics, results files, the report
and figures."""
