# The sensor's depth as it is: the lower bound of every table.
_target_: transdiff.models.raw.RawDepth
