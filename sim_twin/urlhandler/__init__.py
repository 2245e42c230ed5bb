"""pyserial URL handlers of this project: ``rvm2sim://`` (see :mod:`.protocol_rvm2sim`).

pyserial finds ``protocol_<scheme>`` modules in the packages listed in
``serial.protocol_handler_packages``; ``import sim_twin`` appends this one.
"""
