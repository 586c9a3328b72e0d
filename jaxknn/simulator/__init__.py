"""The MOONS controller in named stages.

``sequential``: the original's update order (robots one by one in layout order, every flag of
the priority layer changed in place), the faithful reading.  The synchronous reading, where
every robot reads step ``t`` of all flags, is ``jaxknn.simulator.controller.controller_step``.
"""
