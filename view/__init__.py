"""Drawing a program: one view-data module, PNG (matplotlib) and an HTML page (assets/)."""
