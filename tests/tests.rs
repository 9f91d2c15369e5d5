//! End-to-end tests of the `qbc` binary, one module per theme (the ripgrep layout).

mod util;

mod bad_input;
mod curate;
mod dataset;
mod demo;
mod fixtures;
mod python;
mod reliability;
mod sim;
mod train;
mod viz;
