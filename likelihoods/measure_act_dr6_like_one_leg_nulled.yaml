# ksztri measure config of the act_dr6_like_one_leg_nulled analysis (every other key: the paper's baseline).
legs: [mv, tsz_cib_nulled, mv, mv]
