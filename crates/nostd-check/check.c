/* Calls the no_std core from C: exit status 0 iff the estimates came out right. */
#include <stdio.h>
float physalpaca_nostd_check(void);
int physalpaca_nostd_estimator(float out[2]);
int physalpaca_nostd_friction(float out[4]);
int physalpaca_nostd_state(unsigned int *len);
int main(void) {
    float l = physalpaca_nostd_check();
    printf("no_std core, f32: inverse-ls pole length %.4f m (truth 0.9)\n", l);
    float p[2] = {0.0f, 0.0f};
    int rc = physalpaca_nostd_estimator(p);
    printf("no_std core, f32, shipped adaptive model: m_p %.4f kg, l %.4f m after 50 steps (truth 0.3, 0.9)\n", p[0], p[1]);
    float q[4] = {0.0f, 0.0f, 0.0f, 0.0f};
    int rc_f = physalpaca_nostd_friction(q);
    printf("no_std core, f32: inverse-ls with friction m_p %.4f kg, l %.4f m, b_c %.4f N s/m, b_p %.4f N m s/rad "
           "(truth 0.3, 0.9, 0.5, 0.02)\n", q[0], q[1], q[2], q[3]);
    unsigned int state_len = 0;
    int rc_s = physalpaca_nostd_state(&state_len);
    printf("no_std core, f32: adaptive state saved into a %u-byte stack buffer, restored, continued bit for bit: %s\n",
           state_len, rc_s == 0 ? "yes" : "no");
    int ok = rc_s == 0 && l > 0.88f && l < 0.92f && rc == 0 && p[0] > 0.27f && p[0] < 0.33f && p[1] > 0.81f && p[1] < 0.99f;
    ok = ok && rc_f == 0 && q[0] > 0.29f && q[0] < 0.31f && q[1] > 0.89f && q[1] < 0.91f && q[2] > 0.48f && q[2] < 0.52f
         && q[3] > 0.018f && q[3] < 0.022f;
    return ok ? 0 : 1;
}
