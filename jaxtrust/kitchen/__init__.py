"""The kitchen: layout text, shortest-path tables, the jitted dynamics, observations,
the rule-based partners and rendering. Imports nothing from the learning layers."""
