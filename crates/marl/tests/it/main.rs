//! Integration tests of av-marl: the API contract, the runner, and the study environments.

mod api;
mod intersection;
mod racing;
