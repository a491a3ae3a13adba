"""Online motion planning: B-spline NLP approach to the MP of a tumbling Target, warm-start LUT.

Entry points: `planner.Planner`, `planner.PlanQuery`, `lut.load_lut`; see README.md here.
"""
