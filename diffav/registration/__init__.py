"""Registration of scans to the body model. Arrives with the scan-registration work; nothing
here yet."""
