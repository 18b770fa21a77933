# No edits: the sources as they are (the "existing data" rows of the comparison table).
edit: null
