"""Hardware access behind one interface: the Driver contract (base), the simulated plant (sim),
CAN through python-can and a DBC file (can), a serial DAQ board through pyserial (serial), and
the emulators that play that hardware for hardware-in-the-loop tests."""
from avis.drivers.base import (
    DRIVERS, N_CHANNELS, ActuatorCommand, Driver, DriverError, DriverInitializationError,
    DriverOperationError, DriverState, DriverStateError, DriverTimeoutError, LinkFault, SensorFrame,
    driver_class,
)

__all__ = ["DRIVERS", "N_CHANNELS", "ActuatorCommand", "Driver", "DriverError", "DriverInitializationError",
           "DriverOperationError", "DriverState", "DriverStateError", "DriverTimeoutError", "LinkFault",
           "SensorFrame", "driver_class"]
