"""The Bosch BNO055 on a UART: registers, framing, driver, emulator, live source, benchmark.

- ``registers``: every address, framing byte, status code, LSB scale and timing, with its
  datasheet section.
- ``protocol``: framing only (datasheet 4.7).
- ``driver.BNO055``: open, close and ``read_sample()``, composed of ``link`` (validated, retried
  register access behind one lock), ``operations`` (reset, configuration, modes, offsets, axis
  map, self test) and ``burst`` (the 51-byte sample burst, 0x08..0x3A, decoded).
- ``emulator.Bno055Emulator`` (in this process) / ``emulator.EmulatorProcess`` (its own
  process): a BNO055 on a pty, with fault switches.
- ``live.LiveImuSource``: the ``--source live`` IMU; reconnects and restores the calibration.
- ``gpio.ResetPin``: the optional nRESET line (gpiozero).
- ``bench.measure_uart_hz``: samples/s through the driver against the emulator.
"""
