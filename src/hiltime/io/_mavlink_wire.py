"""MAVLink wire constants shared by :mod:`hiltime.io.mavlink` and its compiled walk."""

STX_V1 = 0xFE
STX_V2 = 0xFD
HEADER_V1 = 6  # STX len seq sysid compid msgid
HEADER_V2 = 10  # STX len incompat compat seq sysid compid msgid[3]
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01

# frame status codes (FrameTable.status)
OK = 0
BAD_CRC = 1
UNKNOWN_MSGID = 2  # no CRC_EXTRA known: the CRC cannot be checked
BAD_FLAGS = 3  # v2 incompat flags other than "signed": pymavlink refuses the frame
