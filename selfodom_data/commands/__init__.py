"""One module per ``selfodom-data`` command; each registers itself on ``selfodom_data.cli`` apps."""
