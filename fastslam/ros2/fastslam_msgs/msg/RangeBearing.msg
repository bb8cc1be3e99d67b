float64 range_m
float64 bearing_rad
int32 id
