"""Informative pair selection (paper section 2.1): frames -> the chosen pair and every candidate's measurements."""
