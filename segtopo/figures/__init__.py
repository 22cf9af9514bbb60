"""Figures drawn from the tables the stages return (matplotlib, Agg backend)."""
