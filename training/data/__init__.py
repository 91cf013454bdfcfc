"""Datasets: the synthetic multi-modal simulator and the RADIal readers (numpy only)."""
