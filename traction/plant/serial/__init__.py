"""The real forceps over a serial link: the wire protocol (:mod:`~traction.plant.serial.protocol`,
``docs/protocol.md``), the link (:mod:`~traction.plant.serial.link`) and the plant that talks
it (:mod:`~traction.plant.serial.plant`)."""
