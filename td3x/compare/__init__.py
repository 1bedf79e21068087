"""The paper's comparison: every planner on one problem set, scored alike; tables, figures."""
