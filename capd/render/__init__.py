"""Pictures of motions: frames drawn with matplotlib (Agg), POV-Ray scenes, curves over time.

``scene`` turns any take into what is drawn (markers, a skeleton's bones, the floor) and holds
the one camera model every output shares; ``frames`` draws it to PNG frames, a GIF or a video
(ffmpeg), ``povray`` writes POV-Ray scenes, ``curves`` plots joint angles or markers over time.
"""
