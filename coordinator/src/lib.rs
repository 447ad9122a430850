//! Experiment schedule, test protocol, results and plots.
