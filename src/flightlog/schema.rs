//! The column names of the flight-log CSV, in file order (documented on [`LogRecord`]).
//!
//! The writer and the reader both walk this list, so the file layout is defined once.
//!
//! [`LogRecord`]: super::LogRecord

use crate::control::types::MAX_BASIS;

/// Number of columns of a flight log.
pub const COLUMN_COUNT: usize = 87;

/// Index of the first critic-weight column (`w_0`).
pub(crate) const W_FIRST: usize = 60;

/// The header of a flight log, in file order.
pub const COLUMNS: [&str; COLUMN_COUNT] = [
    "t",
    "t_vehicle",
    "pd_x",
    "pd_y",
    "pd_z",
    "vd_x",
    "vd_y",
    "vd_z",
    "ad_x",
    "ad_y",
    "ad_z",
    "p_x",
    "p_y",
    "p_z",
    "v_x",
    "v_y",
    "v_z",
    "ep_x",
    "ep_y",
    "ep_z",
    "ev_x",
    "ev_y",
    "ev_z",
    "dhat_x",
    "dhat_y",
    "dhat_z",
    "delta_x",
    "delta_y",
    "delta_z",
    "ptrue_x",
    "ptrue_y",
    "ptrue_z",
    "lambda1_0",
    "lambda1_1",
    "lambda1_2",
    "lambda1_3",
    "lambda1_4",
    "lambda1_5",
    "lambda2_0",
    "lambda2_1",
    "lambda2_2",
    "lambda2_3",
    "lambda2_4",
    "lambda2_5",
    "uf_x",
    "uf_y",
    "uf_z",
    "uq_x",
    "uq_y",
    "uq_z",
    "vq_x",
    "vq_y",
    "vq_z",
    "u_x",
    "u_y",
    "u_z",
    "uraw_x",
    "uraw_y",
    "uraw_z",
    "limited",
    "w_0",
    "w_1",
    "w_2",
    "w_3",
    "w_4",
    "w_5",
    "w_6",
    "w_7",
    "w_8",
    "w_9",
    "w_10",
    "w_11",
    "w_12",
    "w_13",
    "w_14",
    "w_15",
    "w_16",
    "w_17",
    "w_18",
    "w_19",
    "w_20",
    "value",
    "J",
    "J_e",
    "J_v",
    "phase",
    "supervisor",
];

// The weight block must hold exactly the largest basis.
const _: () = assert!(W_FIRST + MAX_BASIS + 6 == COLUMN_COUNT);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn column_names_are_unique() {
        for (i, a) in COLUMNS.iter().enumerate() {
            for b in &COLUMNS[i + 1..] {
                assert_ne!(a, b);
            }
        }
    }

    #[test]
    fn weight_block_is_where_the_index_says() {
        assert_eq!(COLUMNS[W_FIRST], "w_0");
        assert_eq!(COLUMNS[W_FIRST + MAX_BASIS - 1], "w_20");
        assert_eq!(COLUMNS[W_FIRST - 1], "limited");
        assert_eq!(COLUMNS[W_FIRST + MAX_BASIS], "value");
    }
}
