"""From measurements to a skeleton's motion, and from one skeleton to another; no file formats.

``capd.solve.fit`` turns a take of markers or sensors into a take with joints (the SDF's skeleton,
link lengths fixed, rotations fitted); ``capd.solve.retarget`` moves a take with joints onto
another SDF's skeleton (its proportions and rest pose). Both return takes, which the formats
write.
"""
