import os
import tempfile

_tmp = tempfile.mkdtemp(prefix="pbetc-msg-schemas-")
os.environ.setdefault("HOME", _tmp)
os.environ.setdefault("ROS_LOG_DIR", os.path.join(_tmp, "log"))
