"""Landing-impact (drop) simulation of the strut in a two-mass landing gear (docs/drop.md).

ROS-free physics: :mod:`.gear` (the gear's masses, tyre, lift and sink speed, scaled to the lab
strut), :mod:`.struts` (the project's strut model, or a known spring-damper, as the force
element), :mod:`.simulate` (the two masses and the strut's states integrated together, a current
law in the loop), :mod:`.merit` (figures of merit of one drop).
"""
