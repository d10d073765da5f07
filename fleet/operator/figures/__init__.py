"""Figures: a plan (Fig. 7-like) and a flown run, drawn the same way."""
