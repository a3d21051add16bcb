"""The whole job (``cipher run``): select, reconstruct, segment, evaluate, and the HTML report."""
