"""The whole culvert from one video (``cipher map``): a chain of informative pairs joined into one map."""
