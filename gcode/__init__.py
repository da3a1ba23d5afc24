"""Programs: write contract G-code (writer) and read it back (reader) into plain arrays (model)."""
