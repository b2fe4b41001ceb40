//! Unit tests of the driver's helpers.

use super::*;

#[test]
fn view_offsets_follow_the_method() {
    let deg =
        |v: Vec<f32>| -> Vec<i32> { v.iter().map(|r| r.to_degrees().round() as i32).collect() };
    assert_eq!(
        deg(view_offsets(7, 40.0)),
        vec![-120, -80, -40, 40, 80, 120, 0]
    );
    assert_eq!(deg(view_offsets(3, 60.0)), vec![-60, 60, 0]);
    assert_eq!(deg(view_offsets(1, 60.0)), vec![0]);
    assert_eq!(view_offsets(4, 30.0).len(), 4);
}
