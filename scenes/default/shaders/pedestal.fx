// Pedestal: simulated with the statue (PRT material 2, they shadow each other) and a blocker
// of the floor's simulation.
/*PRT
Prt Receiver 2 SHOrder(6) Rays(1024) DiffuseCoef(0.55, 0.52, 0.5)
Prt Blocker 0
*/

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
