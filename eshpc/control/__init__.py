"""The controllers (paper Section IV): the ES-CLF, the perception barrier, the rotor limits,
the geometric controllers, and the MPCs in :mod:`eshpc.control.mpc`."""
