//! OpenVDB I/O (placeholder).
