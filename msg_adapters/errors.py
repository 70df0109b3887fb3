"""The one exception type for malformed messages."""


class MessageFormatError(ValueError):
    """A ROS message whose fields are inconsistent or unsupported.

    The message names the field and the expected value, e.g.
    ``Image.step is 1000, expected >= width * 3 = 1920 for encoding 'rgb8'``.
    Bad numpy arrays handed to the builders raise plain ``ValueError`` instead.
    """
