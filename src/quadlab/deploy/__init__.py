"""Taking the controller to a flight controller (thesis section 6.1): the PID cascade as C99
(``export_c``) and the MAVLink software/hardware-in-the-loop bridge (``sitl``).
"""
