//! Neural classifiers (in progress).
